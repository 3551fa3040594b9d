"""The BDD-X pipeline on the synthetic world: drives, the end-to-end driver, its features, captions.

1. render the splits (cached with ``--cache``) and derive each frame's controls;
2. train the end-to-end driver on the training frames, then freeze it (the official caption model reads
   precomputed driver features too);
3. run it over every frame, cut the drives into captioned segments and build the vocabulary from the
   training justifications;
4. train a caption model on the training segments and score its greedy justifications on a split.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..data.samples import DrivingData, generate_split
from ..training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from ..training.config import Preset, get_preset
from .analysis import part_accuracies
from .controls import Controls, ControlStatistics, drive_controls
from .data import CaptionInputs, CaptionSegments, caption_inputs, caption_segments
from .driver import ControlDriver, DriverFeatures, driver_errors, extract_driver_features, train_driver
from .metrics import caption_scores
from .model import CaptionConfig, CaptionNet, caption_loss
from .vocabulary import Vocabulary

__all__ = ["CaptionRun", "Prepared", "SplitCaptions", "load_captioner", "prepare", "save_captioner"]

Log = Callable[[str], None]


@dataclass(frozen=True)
class CaptionRun:
    """Everything that fixes a caption experiment but the caption model itself."""

    preset: str = "tiny"
    data_seed: int = 0
    driver_seed: int = 0
    driver_steps: int = 600
    caption_steps: int = 1500
    caption_batch: int = 32
    caption_lr: float = 1e-3
    drives: dict[str, int] = field(default_factory=dict)
    """Drives per split, where they differ from the preset's."""
    data: str = "synthetic"
    """``synthetic`` (the rendered world, captions from the grammar) or ``bddx`` (read from ``data_dir``)."""
    data_dir: str | None = None

    def __post_init__(self) -> None:
        if self.data not in ("synthetic", "bddx"):
            raise ValueError(
                f"the caption commands read --data synthetic or bddx, got {self.data!r} (HDD has no captions)"
            )
        if self.data == "bddx" and not self.data_dir:
            raise ValueError("--data bddx needs --data-dir, the folder holding BDD-X (see docs/driving.md)")

    def world_preset(self) -> Preset:
        return get_preset(self.preset)

    def split_drives(self, split: str) -> int:
        preset = self.world_preset()
        default = preset.drives(split)
        return self.drives.get(split, default)


@dataclass(frozen=True)
class SplitCaptions:
    """One split: its frames, controls, the frozen driver's features and the captioned segments."""

    data: DrivingData
    controls: Controls
    features: DriverFeatures
    segments: CaptionSegments

    def inputs(self, vocabulary: Vocabulary, layer: str) -> CaptionInputs:
        return caption_inputs(self.segments, self.features, vocabulary, layer)


@dataclass
class Prepared:
    run: CaptionRun
    driver: ControlDriver
    stats: ControlStatistics
    vocabulary: Vocabulary
    splits: dict[str, SplitCaptions]


def _split_data(
    run: CaptionRun, split: str, cache: Path | None, progress: bool, log: Log
) -> tuple[DrivingData, Controls, CaptionSegments]:
    """A split's frames, controls and captioned segments, from the synthetic world or from BDD-X."""
    preset = run.world_preset()
    if run.data == "bddx":
        from .bddx import load_bddx

        assert run.data_dir is not None
        loaded = load_bddx(
            Path(run.data_dir), split, preset.world.height, preset.world.width, preset.world.context, log=log
        )
        return loaded.data, loaded.controls, loaded.segments
    data = generate_split(
        preset.world.config(),
        split,
        run.split_drives(split),
        preset.world.context,
        run.data_seed,
        cache,
        progress,
    )
    fps = preset.world.config().fps
    controls = drive_controls(data.speeds, data.headings, data.positions, data.drive_index, fps)
    return data, controls, caption_segments(data, fps, run.data_seed, split)


def prepare(
    run: CaptionRun,
    splits: tuple[str, ...] = ("train", "val", "test"),
    *,
    driver: ControlDriver | None = None,
    stats: ControlStatistics | None = None,
    vocabulary: Vocabulary | None = None,
    cache: Path | None = None,
    progress: bool = False,
    log: Log = print,
) -> Prepared:
    """Steps 1-3; a given driver, statistics and vocabulary (from a checkpoint) are used as they are."""
    preset = run.world_preset()
    raw = {split: _split_data(run, split, cache, progress, log) for split in splits}
    if stats is None:
        stats = ControlStatistics.of(raw["train"][1])
    if driver is None:
        log(f"training the end-to-end driver for {run.driver_steps} steps")
        data, controls, _ = raw["train"]
        driver, _ = train_driver(
            preset.backbone, data, controls, stats, steps=run.driver_steps, batch_size=preset.training.batch_size,
            learning_rate=preset.training.learning_rate, seed=run.driver_seed, log=log,
        )  # fmt: skip
    prepared: dict[str, SplitCaptions] = {}
    for split, (data, controls, segments) in raw.items():
        if not len(segments):
            raise ValueError(f"the {split} split has no captioned segment")
        features = extract_driver_features(driver, data, controls, stats)
        prepared[split] = SplitCaptions(data, controls, features, segments)
    if vocabulary is None:
        vocabulary = Vocabulary.build(prepared["train"].segments.justifications)
    return Prepared(run, driver, stats, vocabulary, prepared)


def train_captioner(
    config: CaptionConfig, prepared: Prepared, *, seed: int, log: Log = print
) -> tuple[CaptionNet, list[float]]:
    """Adam with teacher forcing on the training segments, batches drawn with replacement."""
    run = prepared.run
    train = prepared.splits["train"].inputs(prepared.vocabulary, config.layer)
    torch.manual_seed(seed)
    model = CaptionNet(config, train.layer.shape[-1], train.decision.shape[-1], len(prepared.vocabulary))
    optimizer = torch.optim.Adam(model.parameters(), lr=run.caption_lr)
    losses = []
    model.train()
    for step in range(run.caption_steps):
        indices = np.random.default_rng([seed, step, 11]).integers(len(train), size=run.caption_batch)
        batch = train.take(indices)
        loss = caption_loss(model(batch), batch.tokens)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        if (step + 1) % max(run.caption_steps // 3, 1) == 0:
            log(f"  {config.label} step {step + 1:4d}  loss {np.mean(losses[-100:]):.3f}")
    return model.eval(), losses


def generate(
    model: CaptionNet, inputs: CaptionInputs, vocabulary: Vocabulary, temperature: float = 0.0, seed: int = 0
) -> list[str]:
    """One justification per segment: greedy at temperature 0, sampled (seeded) otherwise."""
    generator = torch.Generator().manual_seed(seed)
    ids = model.generate(inputs, temperature=temperature, generator=generator)
    return [vocabulary.decode(row) for row in ids.tolist()]


def evaluate(
    model: CaptionNet, prepared: Prepared, split: str = "test", *, meteor: bool = True
) -> tuple[dict[str, float], list[str]]:
    """The caption scores of greedy justifications on ``split``, with the driver's errors there."""
    part = prepared.splits[split]
    hypotheses = generate(model, part.inputs(prepared.vocabulary, model.config.layer), prepared.vocabulary)
    scores = caption_scores(part.segments.justifications, hypotheses, meteor=meteor)
    segments = part.segments
    if segments.reasons:  # the synthetic world: which parts of the justifications are right
        scores.update(part_accuracies(segments.reasons, segments.colors, segments.sides, hypotheses))
    scores.update(driver_errors(part.features, part.controls))
    return scores, hypotheses


def save_captioner(
    path: Path, config: CaptionConfig, prepared: Prepared, model: CaptionNet, seed: int
) -> None:
    save_checkpoint(
        path,
        config={"run": asdict(prepared.run), "caption": asdict(config), "seed": seed},
        step=prepared.run.caption_steps,
        state={
            "driver": prepared.driver.state_dict(),
            "caption": model.state_dict(),
            "vocabulary": list(prepared.vocabulary.words),
            "stats": {"mean": prepared.stats.mean.tolist(), "std": prepared.stats.std.tolist()},
        },
    )


def load_captioner(
    path: Path,
    splits: tuple[str, ...],
    *,
    data_dir: str | None = None,
    cache: Path | None = None,
    progress: bool = False,
    log: Log = print,
) -> tuple[CaptionConfig, Prepared, CaptionNet]:
    """A trained caption model with its frozen driver, re-run over the ``splits`` it will be used on.
    ``data_dir`` replaces the dataset folder the checkpoint recorded (a BDD-X copy moved elsewhere)."""
    values, contents = load_checkpoint(path)
    try:
        run = CaptionRun(**values["run"])
        if data_dir is not None:
            run = replace(run, data_dir=data_dir)
        config = CaptionConfig(**values["caption"])
        vocabulary = Vocabulary(tuple(contents["vocabulary"]))
        stats = ControlStatistics(
            np.array(contents["stats"]["mean"], np.float32), np.array(contents["stats"]["std"], np.float32)
        )
        driver = ControlDriver(run.world_preset().backbone)
        driver.load_state_dict(contents["driver"])
    except (KeyError, TypeError, RuntimeError) as error:
        raise CheckpointError(f"checkpoint {path} is not a caption checkpoint: {error}") from None
    prepared = prepare(
        run,
        splits,
        driver=driver.eval(),
        stats=stats,
        vocabulary=vocabulary,
        cache=cache,
        progress=progress,
        log=log,
    )
    part = prepared.splits[splits[0]].inputs(vocabulary, config.layer)
    model = CaptionNet(config, part.layer.shape[-1], part.decision.shape[-1], len(vocabulary))
    try:
        model.load_state_dict(contents["caption"])
    except RuntimeError as error:
        raise CheckpointError(f"checkpoint {path}: the caption weights do not fit: {error}") from None
    return config, prepared, model.eval()
