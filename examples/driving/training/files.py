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
import shutil
import stat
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
_FULL_BELOW = 1 << 20
"""Free bytes under which a failed write is put down to a full disk."""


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
    try:
        descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as error:
        raise OutputError(f"{path} cannot be written ({error.strerror}); choose another --out") from None
    try:
        with os.fdopen(descriptor, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException as error:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        reason = _write_failure(error, path.parent)
        if reason is None:
            raise
        kept = "the previous file is kept" if path.exists() else "nothing was written"
        raise OutputError(f"{path} could not be written ({reason}); {kept}") from error


def _write_failure(error: BaseException, folder: Path) -> str | None:
    """Why writing into ``folder`` failed, where the cause is the file system's (a full disk, a quota, a
    read-only mount); ``None`` for any other error. torch's serializer reports a short write as a
    ``RuntimeError`` with no errno, so a full disk is also recognised by the space left."""
    if isinstance(error, OSError) and error.errno is not None:
        return os.strerror(error.errno)
    if isinstance(error, (OSError, RuntimeError)):
        with contextlib.suppress(OSError):
            if shutil.disk_usage(folder).free < _FULL_BELOW:
                return "no space left on the device"
    return None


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
    lock is the operating system's (``flock``), so a killed run leaves no stale lock behind. The lock
    file is opened without following a link, and refused, by path, when it is a link, a folder or
    anything but a regular file: a planted ``.run.lock`` never redirects the write elsewhere."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"--out {out} cannot be created ({error.strerror}); choose another --out") from None
    path = out / LOCK_NAME
    handle = _open_lock(path)
    try:
        if not _try_lock(handle):
            handle.seek(0)
            holder = handle.read(200).strip() or "another process"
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


def _open_lock(path: Path) -> IO[str]:
    """``path`` opened for reading and writing, created if absent, never through a link."""
    if path.is_symlink():
        raise OutputError(
            f"{path} is a symbolic link; a run's lock must be a file of its own: remove it or choose "
            "another --out"
        )
    if path.exists() and not path.is_file():
        kind = "a folder" if path.is_dir() else "not a regular file"
        raise OutputError(f"{path} is {kind}; a run's lock must be a file: remove it or choose another --out")
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        descriptor = os.open(path, flags | getattr(os, "O_NONBLOCK", 0), 0o644)
    except OSError as error:  # a link planted between the check and the open (ELOOP), a read-only place
        raise OutputError(
            f"{path}: the run's lock cannot be opened ({error.strerror}); choose another --out"
        ) from None
    if not stat.S_ISREG(os.fstat(descriptor).st_mode):  # a FIFO or device named .run.lock
        os.close(descriptor)
        raise OutputError(f"{path} is not a regular file; remove it or choose another --out")
    return os.fdopen(descriptor, "r+")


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
