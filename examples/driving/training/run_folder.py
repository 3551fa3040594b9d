"""A command never silently replaces another run's results in its ``--out`` folder.

Every record a command writes says which run it belongs to: a checkpoint holds its run's configuration,
and the JSON results hold ``"run"``, the options that produced them. Before writing, a command compares
its own run with what the folder holds and refuses a different one, naming the difference and the two
ways out: another ``--out``, or ``--overwrite`` to replace that run on purpose.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .checkpoint import CheckpointError, load_checkpoint

__all__ = ["RunFolderError", "check_checkpoint_owner", "check_record_owner", "differences", "run_identity"]

# Options that change where or how visibly a command runs, not what it computes.
_NOT_IDENTITY = frozenset({"out", "no_progress", "threads", "cache", "overwrite", "samples"})


class RunFolderError(ValueError):
    """``--out`` holds another run's results, which the command would replace."""


def run_identity(args: argparse.Namespace) -> dict[str, Any]:
    """The options that determine a command's results, JSON-safe (paths as strings)."""
    values = {key: value for key, value in vars(args).items() if key not in _NOT_IDENTITY}
    return json.loads(json.dumps(values, sort_keys=True, default=str))


def differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    """``"name: old -> new"`` for every leaf where two JSON-like values differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        found = []
        for key in sorted(set(old) | set(new)):
            found += differences(old.get(key), new.get(key), f"{prefix}{key}.")
        return found
    return [] if old == new else [f"{prefix.rstrip('.')}: {old!r} -> {new!r}"]


def _refuse(path: Path, what: str, changed: list[str]) -> RunFolderError:
    shown = "; ".join(changed[:4]) + ("; ..." if len(changed) > 4 else "")
    return RunFolderError(
        f"{path} holds {what} ({shown}); this command would replace it. Choose another --out for this "
        "run, or pass --overwrite to replace that one"
    )


def check_checkpoint_owner(
    path: Path,
    config: dict[str, Any],
    *,
    overwrite: bool,
    same_run: Callable[[dict[str, Any]], Any] = lambda config: config,
) -> None:
    """Refuse to write a checkpoint of ``config`` over one of another configuration (compared through
    ``same_run``: training on to more steps is the same run)."""
    if overwrite or not path.exists():
        return  # a checkpoint that is a folder is refused before any command runs (`check_output_folder`)
    try:
        saved, contents = load_checkpoint(path)
    except CheckpointError as error:
        raise RunFolderError(
            f"{path} holds a file that is not a readable checkpoint ({error}); choose another --out, or "
            "pass --overwrite to replace it"
        ) from None
    if same_run(saved) != same_run(config):
        changed = differences(same_run(saved), same_run(config))
        raise _refuse(path, f"another run's checkpoint (step {int(contents['step'])})", changed)


def check_record_owner(path: Path, identity: dict[str, Any], *, overwrite: bool, key: str = "run") -> None:
    """Refuse to write the JSON record ``path`` for ``identity`` over another run's (the record's
    ``key`` says which run made it)."""
    if path.exists() and not path.is_file():
        raise RunFolderError(f"{path} is not a file (a folder?); move it away or choose another --out")
    if overwrite or not path.exists():
        return
    try:
        recorded = json.loads(path.read_text()).get(key)
    except (json.JSONDecodeError, OSError, AttributeError, UnicodeDecodeError):
        recorded = None
    if recorded is None:
        raise _refuse(path, "results that do not say which run made them", ["unknown run"])
    if recorded != identity:
        raise _refuse(path, "another run's results", differences(recorded, identity))
