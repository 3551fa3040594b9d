"""Writing a run's files so that no other writer, crash or planted link can destroy them.

Each file is written to a temporary of its own, created exclusively (``O_EXCL``: a name that already
exists, a symlink included, is never opened) under a unique name in the destination's folder, then
renamed over the destination in one step: a crash mid-write leaves the old file, and two writers never
share a temporary. A folder holding a run is locked while a command writes to it (`run_lock`), so a
second command into the same ``--out`` is refused at once instead of both reporting success.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

__all__ = [
    "OutputError",
    "check_output_folder",
    "run_lock",
    "write_atomically",
    "write_csv_atomically",
    "write_json_atomically",
    "write_text_atomically",
]

LOCK_NAME = ".run.lock"


class OutputError(ValueError):
    """``--out`` cannot hold this run: it is a file, a result is a folder, or another run is writing."""


def check_output_folder(out: Path, files: tuple[str, ...] = ()) -> None:
    """Refuse ``out`` when it is not a folder, or when one of the ``files`` a command writes there is
    something else than a file (a folder, say): found before any work is done, not after."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file, not a folder; choose a folder for this run's results")
    for name in files:
        path = out / name
        if path.exists() and not path.is_file():
            raise OutputError(
                f"{path} is not a file (a folder?); this command writes its results there: move it away "
                "or choose another --out"
            )


def write_atomically(path: Path, write: Callable[[IO[bytes]], Any]) -> None:
    """Call ``write(handle)`` on an exclusive temporary beside ``path``, then rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() and not path.is_file():
        raise OutputError(f"{path} is not a file (a folder?); move it away or choose another --out")
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def write_text_atomically(path: Path, text: str) -> None:
    write_atomically(path, lambda handle: handle.write(text.encode()))


def write_csv_atomically(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """A CSV file of ``header`` and ``rows``, written as `write_text_atomically` writes."""
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(header)
    writer.writerows(rows)
    write_text_atomically(path, text.getvalue())


@contextlib.contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Hold ``out``'s lock while the block runs; `OutputError` at once if another process holds it. The
    lock is the operating system's (``flock``), so a killed run leaves no stale lock behind."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_NAME
    handle = open(path, "a+")  # noqa: SIM115 (held open for the block)
    try:
        if not _try_lock(handle):
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise OutputError(
                f"another run ({holder}) is writing to {out}; wait for it to finish or choose another --out"
            )
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}")
        handle.flush()
        yield
    finally:
        handle.close()  # closing releases the lock


def _try_lock(handle: IO[str]) -> bool:
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        try:
            msvcrt.locking(handle.fileno(), msvcrt.LK_NBLCK, 1)  # type: ignore[attr-defined]
        except OSError:
            return False
        return True
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def write_json_atomically(path: Path, values: Any) -> None:
    """``values`` as indented JSON, written as `write_text_atomically` writes: the one JSON writer of the
    example's results. NumPy and torch scalars become Python numbers, paths their text."""
    write_text_atomically(path, json.dumps(values, indent=2, default=_json_value) + "\n")


def _json_value(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    try:
        return value.item()  # a NumPy scalar or a one-element array or tensor
    except (AttributeError, TypeError, ValueError, RuntimeError):
        raise TypeError(f"{type(value).__name__} is not JSON: {value!r}") from None
