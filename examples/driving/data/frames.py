"""Frames of the raw videos: extraction with ffmpeg, and reading the extracted JPEG files.

The official code extracts every frame with ffmpeg (HDD) or OpenCV (BDD-X); here ffmpeg does both, at
the size the network reads, numbered from 1 as ffmpeg's ``%06d`` pattern numbers them.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

from .errors import DatasetError

__all__ = ["extract_frames", "read_frame", "require_ffmpeg"]


def require_ffmpeg() -> str:
    """The path of ``ffmpeg``, or an error that names it."""
    found = shutil.which("ffmpeg")
    if found is None:
        raise DatasetError(
            "ffmpeg",
            "the frames are extracted from the raw videos with ffmpeg, which was not found on PATH; install "
            "it (for example `apt-get install ffmpeg`) or extract the frames beforehand",
        )
    return found


def extract_frames(video: Path, folder: Path, height: int, width: int, every: int = 1) -> int:
    """Write every ``every``-th frame of ``video`` to ``folder/%06d.jpg`` at ``height x width``; returns the
    number written. A folder that already holds frames is reused."""
    existing = sorted(folder.glob("*.jpg"))
    if existing:
        return len(existing)
    if not video.is_file():
        raise DatasetError(video, "video not found")
    ffmpeg = require_ffmpeg()
    folder.mkdir(parents=True, exist_ok=True)
    selection = f"select='not(mod(n\\,{every}))'," if every > 1 else ""
    command = [
        ffmpeg, "-loglevel", "error", "-i", str(video), "-vf", f"{selection}scale={width}:{height}",
        "-vsync", "0", "-qscale:v", "2", str(folder / "%06d.jpg"),
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        shutil.rmtree(folder, ignore_errors=True)
        raise DatasetError(video, f"ffmpeg could not read the video: {result.stderr.strip()[:300]}")
    return len(list(folder.glob("*.jpg")))


def read_frame(path: Path, height: int, width: int) -> np.ndarray:
    """``(height, width, 3)`` uint8 RGB of an image file; a missing or corrupt file names itself."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            image.load()
            rgb = image.convert("RGB")
    except FileNotFoundError:
        raise DatasetError(path, "frame not found") from None
    except (UnidentifiedImageError, OSError) as error:
        raise DatasetError(path, f"corrupt frame ({error})") from None
    if rgb.size != (width, height):
        rgb = rgb.resize((width, height), Image.Resampling.BILINEAR)
    return np.asarray(rgb, dtype=np.uint8)
