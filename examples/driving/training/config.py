"""Presets: the sizes of the world, the network and the training run, by name."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..model.backbone import BackboneSpec, output_size
from ..world.simulate import WorldConfig


@dataclass(frozen=True)
class Preset:
    """Everything a preset fixes. ``context`` past frames are seen with the current one (HDD: 20).

    The learning rate rises linearly over ``warmup_steps`` and then follows ``schedule``: ``constant``
    (the official code's) or ``cosine`` (half a cosine from ``learning_rate`` down to 0 at ``steps``).
    """

    name: str
    backbone: BackboneSpec
    height: int
    width: int
    context: int
    batch_size: int
    steps: int
    learning_rate: float
    train_drives: int
    val_drives: int
    test_drives: int
    drive_seconds: float
    warmup_steps: int = 0
    schedule: str = "constant"

    def world(self) -> WorldConfig:
        return WorldConfig(height=self.height, width=self.width, drive_seconds=self.drive_seconds)

    def check(self) -> None:
        """Raise if the frames are too small for the network's four stride-2 reductions."""
        if output_size(self.height) < 2 or output_size(self.width) < 2:
            raise ValueError(
                f"preset {self.name!r}: frames of {self.height}x{self.width} pixels leave less than 2x2 "
                f"positions after the backbone's 16x reduction; use frames of at least 24x24"
            )
        if self.schedule not in SCHEDULES:
            raise ValueError(
                f"preset {self.name!r}: schedule must be one of {list(SCHEDULES)}, got {self.schedule!r}"
            )
        if self.context < 2:
            raise ValueError(
                f"preset {self.name!r}: context must be at least 2 past frames, got {self.context}"
            )

    def learning_rate_at(self, step: int) -> float:
        """The learning rate of step ``step`` (0-based): warm-up, then the schedule."""
        rate = self.learning_rate
        if step < self.warmup_steps:
            rate *= (step + 1) / self.warmup_steps
        if self.schedule == "cosine":
            rate *= 0.5 * (1.0 + math.cos(math.pi * step / self.steps))
        return rate

    def replace(self, **changes: object) -> Preset:
        preset = dataclasses.replace(self, **changes)  # type: ignore[arg-type]
        preset.check()
        return preset


SCHEDULES = ("constant", "cosine")

PRESETS = {
    # Sized so that the main job trains and evaluates in a few minutes on 2 CPU cores.
    "tiny": Preset(
        name="tiny",
        backbone=BackboneSpec(stem_mid=8, widths=(12, 24, 48, 96), blocks=(1, 1, 1, 1)),
        height=36,
        width=64,
        context=8,
        batch_size=16,
        steps=900,
        learning_rate=1e-3,
        train_drives=32,
        val_drives=4,
        test_drives=8,
        drive_seconds=120.0,
    ),
    # The paper's network (R(2+1)D-18 sizes), frames and context; its run length is the official code's.
    "paper": Preset(
        name="paper",
        backbone=BackboneSpec(stem_mid=45, widths=(64, 128, 256, 512), blocks=(2, 2, 2, 2)),
        height=90,
        width=160,
        context=20,
        batch_size=12,
        steps=70_000,
        learning_rate=1e-4,
        train_drives=400,
        val_drives=40,
        test_drives=80,
        drive_seconds=300.0,
    ),
}


def get_preset(name: str) -> Preset:
    try:
        preset = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
    preset.check()
    return preset
