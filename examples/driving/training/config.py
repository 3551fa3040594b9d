"""Presets: the sizes of the world, the network, the training run and the evaluation, by name."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from ..model.backbone import BackboneSpec, output_size
from ..world.simulate import WorldConfig


@dataclass(frozen=True)
class WorldSpec:
    """What the data is: the frames' size, each drive's length, and how many past frames (``context``)
    a sample sees with the current one (HDD: 20)."""

    height: int
    width: int
    context: int
    drive_seconds: float

    def config(self) -> WorldConfig:
        """The synthetic world that renders these frames."""
        return WorldConfig(height=self.height, width=self.width, drive_seconds=self.drive_seconds)


@dataclass(frozen=True)
class TrainingSpec:
    """How the driver is trained: on ``train_drives`` drives, ``steps`` batches of ``batch_size``, of
    which a share ``balanced_share`` is drawn balanced over the causes and the rest uniformly
    (`.sampling`; 0: the official code's uniform draws), on the loss
    ``L_drive + explanation_weight · L_explain`` (the official code's weights are 1 and 1).

    The learning rate rises linearly over ``warmup_steps`` and then follows ``schedule``: ``constant``
    (the official code's) or ``cosine`` (half a cosine from ``learning_rate`` down to 0 at ``steps``).
    """

    batch_size: int
    steps: int
    learning_rate: float
    train_drives: int
    warmup_steps: int = 0
    schedule: str = "constant"
    balanced_share: float = 0.0
    explanation_weight: float = 1.0

    def learning_rate_at(self, step: int) -> float:
        """The learning rate of step ``step`` (0-based): warm-up, then the schedule."""
        return scheduled_rate(self.learning_rate, step, self.steps, self.schedule, self.warmup_steps)


def scheduled_rate(rate: float, step: int, steps: int, schedule: str, warmup_steps: int = 0) -> float:
    """The rate of step ``step`` (0-based) of ``steps``: ``rate · min(1, (step+1)/warmup_steps)``, times
    ``(1 + cos(π·step/steps)) / 2`` for the ``cosine`` schedule (1 for ``constant``)."""
    if step < warmup_steps:
        rate *= (step + 1) / warmup_steps
    if schedule == "cosine":
        rate *= 0.5 * (1.0 + math.cos(math.pi * step / steps))
    return rate


@dataclass(frozen=True)
class EvaluationSpec:
    """What a model is scored on: the validation and test drives."""

    val_drives: int
    test_drives: int


@dataclass(frozen=True)
class Preset:
    """A named setting of the four concerns: the world (data), the model (its backbone), the training run
    and the evaluation."""

    name: str
    world: WorldSpec
    backbone: BackboneSpec
    training: TrainingSpec
    evaluation: EvaluationSpec

    def check(self) -> None:
        """Raise if the frames are too small for the network's stride-2 reductions (four, five with the
        stem's pool), the schedule is unknown, or a sample sees fewer than 2 past frames."""
        world, training, pool = self.world, self.training, self.backbone.stem_pool
        if output_size(world.height, stem_pool=pool) < 2 or output_size(world.width, stem_pool=pool) < 2:
            reduction = 2 ** (4 + int(pool))
            raise ValueError(
                f"preset {self.name!r}: frames of {world.height}x{world.width} pixels leave less than 2x2 "
                f"positions after the backbone's {reduction}x reduction; use frames of at least "
                f"{reduction + 1}x{reduction + 1}"
            )
        if training.schedule not in SCHEDULES:
            raise ValueError(
                f"preset {self.name!r}: schedule must be one of {list(SCHEDULES)}, got {training.schedule!r}"
            )
        if not 0.0 <= training.balanced_share <= 1.0:
            raise ValueError(
                f"preset {self.name!r}: balanced_share must lie in [0, 1], got {training.balanced_share!r}"
            )
        if world.context < 2:
            raise ValueError(
                f"preset {self.name!r}: context must be at least 2 past frames, got {world.context}"
            )

    def drives(self, split: str) -> int:
        """The number of drives of ``split``: train, val or test."""
        counts = {
            "train": self.training.train_drives,
            "val": self.evaluation.val_drives,
            "test": self.evaluation.test_drives,
        }
        if split not in counts:
            raise ValueError(f"split must be one of {list(counts)}, got {split!r}")
        return counts[split]

    def replace(self, **changes: Any) -> Preset:
        """This preset with some settings changed, each by its own name (``steps=``, ``height=``: the
        command line's flat options), routed to its concern; checked."""
        parts: dict[str, dict[str, Any]] = {}
        for name, value in changes.items():
            if name == "backbone":
                parts.setdefault("", {})["backbone"] = value
                continue
            concern = SETTINGS.get(name)
            if concern is None:
                raise TypeError(f"Preset.replace: unknown setting {name!r}; known: {sorted(SETTINGS)}")
            parts.setdefault(concern, {})[name] = value
        top = parts.pop("", {})
        for concern, values in parts.items():
            top[concern] = dataclasses.replace(getattr(self, concern), **values)
        preset = dataclasses.replace(self, **top)
        preset.check()
        return preset


SETTINGS = {
    item.name: concern
    for concern, spec in (("world", WorldSpec), ("training", TrainingSpec), ("evaluation", EvaluationSpec))
    for item in dataclasses.fields(spec)
}
"""Each setting's concern, by the setting's (unique) name."""

DEFAULTS = {
    concern: {
        item.name: item.default
        for item in dataclasses.fields(spec)
        if item.default is not dataclasses.MISSING
    }
    for concern, spec in (("world", WorldSpec), ("training", TrainingSpec), ("evaluation", EvaluationSpec))
}
"""Each concern's settings that have a default (those added after the first checkpoints were saved)."""


def nested_preset(values: dict[str, Any]) -> dict[str, Any]:
    """A preset's JSON values in this layout: the flat layout of checkpoints saved before the split
    (every setting beside ``name`` and ``backbone``) is moved into its concerns, and a setting added
    since (``balanced_share``, ``explanation_weight``) takes its default, which is what those runs did."""
    if "world" in values:
        nested = dict(values)
    else:
        nested = {key: values[key] for key in ("name", "backbone") if key in values}
        for name, value in values.items():
            concern = SETTINGS.get(name)
            if concern is not None:
                nested.setdefault(concern, {})[name] = value
            elif name not in nested:
                nested[name] = value  # an unknown key: reported by the constructor, naming it
    for concern, defaults in DEFAULTS.items():
        if isinstance(nested.get(concern), dict):
            nested[concern] = {**defaults, **nested[concern]}
    return nested


SCHEDULES = ("constant", "cosine")

PRESETS = {
    # Sized so that a study trains and evaluates each of its runs in a few minutes on 2 CPU cores.
    "tiny": Preset(
        name="tiny",
        world=WorldSpec(height=36, width=64, context=8, drive_seconds=120.0),
        backbone=BackboneSpec(stem_mid=8, widths=(12, 24, 48, 96), blocks=(1, 1, 1, 1)),
        training=TrainingSpec(batch_size=16, steps=900, learning_rate=1e-3, train_drives=32),
        evaluation=EvaluationSpec(val_drives=4, test_drives=8),
    ),
    # The main job's (``demo``): the tiny world, seen 5 frames at a time (1.3 s at 3 fps), by a network
    # whose first stage has 8 channels and whose stages work at a quarter of the frame's size (the stem's
    # max-pool: a step costs half as much), trained long enough that every seed's driver learns the
    # causes (1600 batches of 32; after 800 or 1200 some had not), with a warm-up, a cosine decay and
    # the explanation loss weighted 3 against the driving loss (docs/driving.md, "Measured", has every
    # recipe tried and its spread over seeds).
    "main": Preset(
        name="main",
        world=WorldSpec(height=36, width=64, context=4, drive_seconds=120.0),
        backbone=BackboneSpec(stem_mid=8, widths=(8, 24, 48, 96), blocks=(1, 1, 1, 1), stem_pool=True),
        training=TrainingSpec(
            batch_size=32,
            steps=1600,
            learning_rate=1e-3,
            train_drives=32,
            warmup_steps=50,
            schedule="cosine",
            explanation_weight=3.0,
        ),
        # 40 test drives: on 8, each cause had 3 to 8 events, and which of them a driver missed moved
        # the mAP as much as the driver did.
        evaluation=EvaluationSpec(val_drives=4, test_drives=40),
    ),
    # The paper's network (R(2+1)D-18 sizes), frames and context; its run length is the official code's.
    "paper": Preset(
        name="paper",
        world=WorldSpec(height=90, width=160, context=20, drive_seconds=300.0),
        backbone=BackboneSpec(stem_mid=45, widths=(64, 128, 256, 512), blocks=(2, 2, 2, 2)),
        training=TrainingSpec(batch_size=12, steps=70_000, learning_rate=1e-4, train_drives=400),
        evaluation=EvaluationSpec(val_drives=40, test_drives=80),
    ),
}


def get_preset(name: str) -> Preset:
    try:
        preset = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
    preset.check()
    return preset
