"""Where the cause task's frames come from: the rendered world, or HDD read from a folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from ..data.samples import DrivingData, generate_split
from .config import Preset
from .distributed import Process, barrier

__all__ = ["DataSource", "load_split"]


@dataclass(frozen=True)
class DataSource:
    """``kind``: ``synthetic`` (rendered from ``seed``, kept in ``cache`` when given) or ``hdd`` (read
    from ``data_dir``). BDD-X has captions, not causes: the caption commands read it."""

    kind: str = "synthetic"
    data_dir: Path | None = None
    seed: int = 0
    cache: Path | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.kind == "bddx":
            raise ValueError(
                "BDD-X has no cause annotations: use --data synthetic or hdd here, or the caption commands"
            )
        if self.kind not in ("synthetic", "hdd"):
            raise ValueError(f"--data must be synthetic or hdd here, got {self.kind!r}")
        if self.kind == "hdd" and self.data_dir is None:
            raise ValueError("--data hdd needs --data-dir, the folder holding HDD (see docs/driving.md)")


def load_split(preset: Preset, split: str, source: DataSource, process: Process | None = None) -> DrivingData:
    """The ``split`` (train, val or test) of ``source`` at the preset's frames and context, with the
    preset's number of drives for a rendered split."""
    drives, world = preset.drives(split), preset.world
    if source.kind == "hdd":
        from ..data.hdd import load_hdd

        assert source.data_dir is not None
        return load_hdd(source.data_dir, split, world.height, world.width, world.context)
    process = process or Process()
    progress = source.progress and process.is_main
    # Under torchrun the main process renders and caches the split; the others read the cache.
    if process.distributed and source.cache is not None and not process.is_main:
        barrier(process)
    # Rendering runs in as many processes as training has threads: the cores it is given.
    data = generate_split(
        world.config(),
        split,
        drives,
        world.context,
        source.seed,
        source.cache,
        progress,
        torch.get_num_threads(),
    )
    if process.distributed and source.cache is not None and process.is_main:
        barrier(process)
    return data
