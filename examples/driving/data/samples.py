"""Splits of drives, cut into HDD-style samples: a window of past frames ending at each frame.

Every frame of every drive is the target of one sample: the window holds it and the ``context`` frames
before it; at the start of a drive the missing past frames are zeros in normalised space, as in the
official HDD loader. Train, validation and test drives come from disjoint seeds: drive ``i`` of split
``k`` is seeded by ``SeedSequence(seed, spawn_key=(k, i))``.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, fields
from functools import partial
from pathlib import Path

import numpy as np
import torch

from ..world.labels import CAUSES
from ..world.simulate import Drive, WorldConfig, simulate_drive

SPLITS = ("train", "val", "test")
CACHE_FORMAT = 4
"""Bumped when the cached arrays change (2: headings and positions; 3: the reactions' subjects; 4: the
causes' boxes), so an old cache is not read."""
# Kinetics-400 statistics, used by the official code to normalise HDD frames.
MEAN = np.array([0.43216, 0.394666, 0.37645], np.float32)
STD = np.array([0.22803, 0.22145, 0.216989], np.float32)


@dataclass(frozen=True)
class DrivingData:
    """All frames of a split, concatenated, with per-frame labels and the drive each belongs to."""

    frames: np.ndarray
    causes: np.ndarray
    blinkers: np.ndarray
    trajectories: np.ndarray
    speeds: np.ndarray
    headings: np.ndarray
    positions: np.ndarray
    drive_index: np.ndarray
    drive_start: np.ndarray
    context: int
    subject_colors: np.ndarray | None = None
    """What each frame's reaction is about, where the world records it (see `.world.simulate.Drive`):
    the car's paint and the side a crossing road user comes from, -1 for none; None for HDD and BDD-X."""
    subject_sides: np.ndarray | None = None
    cause_boxes: np.ndarray | None = None
    """``(n, 4)`` float32: where each frame's cause is in the image, ``(top, bottom, left, right)`` in
    pixels, NaN for none (`.world.simulate.Drive.cause_boxes`); None for HDD and BDD-X."""

    def __len__(self) -> int:
        return len(self.causes)

    @property
    def num_drives(self) -> int:
        return int(self.drive_index.max()) + 1 if len(self) else 0

    def window_indices(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frame indices ``(b, context+1)`` of each sample's window and whether each frame exists."""
        offsets = np.arange(-self.context, 1)
        frames = indices[:, None] + offsets[None]
        valid = frames >= self.drive_start[indices][:, None]
        return np.where(valid, frames, indices[:, None]), valid

    def batch(self, indices: Sequence[int] | np.ndarray) -> dict[str, torch.Tensor]:
        """Tensors for the samples ``indices``: ``frames (b, 3, t, h, w)`` normalised, oldest first,
        ``blinker (b,)``, ``trajectory (b, 13, 2)``, ``cause (b,)``."""
        indices = np.asarray(indices, dtype=np.int64)
        frame_indices, valid = self.window_indices(indices)
        return {
            "frames": normalised_frames(self.frames[frame_indices], valid),
            "blinker": torch.from_numpy(self.blinkers[indices]),
            "trajectory": torch.from_numpy(self.trajectories[indices]),
            "cause": torch.from_numpy(self.causes[indices]),
        }

    def class_frequencies(self) -> np.ndarray:
        """Fraction of samples of each cause class."""
        return np.bincount(self.causes, minlength=len(CAUSES)) / max(len(self), 1)

    def drive(self, index: int) -> np.ndarray:
        """Sample indices of drive ``index``, in time order."""
        if not 0 <= index < self.num_drives:
            raise ValueError(f"drive must be in [0, {self.num_drives}), got {index}")
        return np.flatnonzero(self.drive_index == index)


def normalised_frames(pixels: np.ndarray, valid: np.ndarray) -> torch.Tensor:
    """Frames as the network reads them: ``(pixel / 255 - MEAN) / STD`` per channel, and 0 where
    ``valid`` is False (a frame before the drive's start).

    Shape: ``pixels (b, t, h, w, 3)`` uint8, ``valid (b, t)`` -> ``(b, 3, t, h, w)`` float32, a view of
    channels-last memory. Computed by torch as ``pixel · scale - offset`` on rows of ``w · 3`` values
    (a channel's ``scale = 1 / (255 · STD)`` and ``offset = MEAN / STD`` repeated along the row): rows
    that long keep its kernels vectorised, where numpy's passes over an axis of 3 took a tenth of a
    training step. The result is within a few float32 roundings of the formula.
    """
    b, t, h, w, channels = pixels.shape
    scale, offset = row_normalisation(w)
    rows = torch.from_numpy(pixels).reshape(b, t, h, w * channels).to(torch.float32)
    rows.mul_(scale).sub_(offset)
    rows.masked_fill_(~torch.from_numpy(valid)[:, :, None, None], 0.0)
    return rows.reshape(b, t, h, w, channels).permute(0, 4, 1, 2, 3)


@functools.cache
def row_normalisation(width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`normalised_frames`' ``scale`` and ``offset`` along a row of ``width`` pixels (``width · 3``
    values), computed in float64 and rounded once; the same every step, so kept."""
    std, mean = STD.astype(np.float64), MEAN.astype(np.float64)
    scale = np.tile(1.0 / (255.0 * std), width).astype(np.float32)
    offset = np.tile(mean / std, width).astype(np.float32)
    return torch.from_numpy(scale), torch.from_numpy(offset)


def concatenate(drives: list[Drive], context: int) -> DrivingData:
    lengths = np.array([len(drive.causes) for drive in drives])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return DrivingData(
        frames=np.concatenate([drive.frames for drive in drives]),
        causes=np.concatenate([drive.causes for drive in drives]),
        blinkers=np.concatenate([drive.blinkers for drive in drives]),
        trajectories=np.concatenate([drive.trajectories for drive in drives]),
        speeds=np.concatenate([drive.speeds for drive in drives]),
        headings=np.concatenate([drive.headings for drive in drives]),
        positions=np.concatenate([drive.positions for drive in drives]),
        subject_colors=np.concatenate([drive.subject_colors for drive in drives]),
        subject_sides=np.concatenate([drive.subject_sides for drive in drives]),
        cause_boxes=np.concatenate([drive.cause_boxes for drive in drives]),
        drive_index=np.repeat(np.arange(len(drives)), lengths),
        drive_start=np.repeat(starts, lengths),
        context=context,
    )


def drive_seed(seed: int, split: str, index: int) -> np.random.SeedSequence:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return np.random.SeedSequence(seed, spawn_key=(SPLITS.index(split), index))


def generate_split(
    world: WorldConfig,
    split: str,
    drives: int,
    context: int,
    seed: int = 0,
    cache_dir: Path | None = None,
    progress: bool = False,
    workers: int = 1,
) -> DrivingData:
    """Render ``drives`` drives of a split (or load them from ``cache_dir`` if generated before), in
    ``workers`` processes: each drive is drawn from its own seed, so the split is the same for any number."""
    if drives < 1:
        raise ValueError(f"{split} split: drives must be at least 1, got {drives}")
    cache = None
    if cache_dir is not None:
        key = json.dumps(
            {"world": asdict(world), "split": split, "drives": drives, "seed": seed, "format": CACHE_FORMAT},
            sort_keys=True,
        )
        cache = Path(cache_dir) / f"{split}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
        if cache.exists():
            with np.load(cache, allow_pickle=False) as stored:
                return DrivingData(**{name: stored[name] for name in stored.files}, context=context)
    data = concatenate(render_drives(world, split, drives, seed, workers, progress), context)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        arrays = {
            field.name: getattr(data, field.name)
            for field in fields(data)
            if field.name != "context" and getattr(data, field.name) is not None
        }
        temporary = cache.with_suffix(".tmp.npz")
        np.savez(temporary, **arrays)
        temporary.replace(cache)
    return data


def render_drives(
    world: WorldConfig, split: str, drives: int, seed: int, workers: int, progress: bool
) -> list[Drive]:
    """The split's drives in order, rendered in ``workers`` processes (one: in this one)."""
    seeds = [drive_seed(seed, split, index) for index in range(drives)]
    workers = max(1, min(workers, drives))
    if workers == 1:
        rendered: Iterator[Drive] = map(partial(simulate_drive, world), seeds)
        return list(_with_progress(rendered, split, drives, progress))
    with ProcessPoolExecutor(workers) as pool:
        rendered = pool.map(partial(simulate_drive, world), seeds)
        return list(_with_progress(rendered, split, drives, progress))


def _with_progress(drives: Iterator[Drive], split: str, total: int, progress: bool) -> Iterator[Drive]:
    if not progress:
        return drives
    from tqdm.auto import tqdm

    return iter(tqdm(drives, desc=f"rendering {split} drives", unit="drive", total=total, leave=False))


def describe(data: DrivingData, name: str) -> str:
    """One line: the split's size and its class frequencies."""
    counts = np.bincount(data.causes, minlength=len(CAUSES))
    parts = ", ".join(f"{cause} {count / len(data):.1%}" for cause, count in zip(CAUSES, counts))
    return f"{name}: {data.num_drives} drives, {len(data)} frames ({parts})"
