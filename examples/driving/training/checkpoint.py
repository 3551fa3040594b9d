"""Checkpoints that load safely: tensors, numbers and strings only, read with ``weights_only=True``."""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from .files import write_atomically

FORMAT = "fusionlib-driving/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, of another format, or of another configuration."""


def save_checkpoint(path: Path, *, config: dict[str, Any], step: int, state: dict[str, Any]) -> None:
    """Write atomically through an exclusive, uniquely named temporary (`.files.write_atomically`): a crash
    mid-write leaves the previous checkpoint intact, and a planted link is never followed."""
    contents = {"format": FORMAT, "config": json.dumps(config, sort_keys=True), "step": step, **state}
    write_atomically(Path(path), lambda handle: torch.save(contents, handle))


def load_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Return ``(config, contents)``; raise `CheckpointError` naming the file and the reason."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file (a folder?)")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        contents = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as error:
        raise CheckpointError(f"checkpoint {path} is corrupt or not a checkpoint: {error}") from None
    if not isinstance(contents, dict) or contents.get("format") != FORMAT:
        found = contents.get("format") if isinstance(contents, dict) else type(contents).__name__
        raise CheckpointError(f"checkpoint {path}: expected format {FORMAT!r}, got {found!r}")
    try:
        config = json.loads(contents["config"])
    except (KeyError, TypeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"checkpoint {path}: unreadable configuration ({error})") from None
    return config, contents
