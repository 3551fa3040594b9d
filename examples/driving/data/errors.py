"""The error of the dataset loaders: it names the file and what is wrong with it."""

from __future__ import annotations

from pathlib import Path

__all__ = ["DatasetError", "require_columns"]


class DatasetError(ValueError):
    """A dataset file that is missing, malformed or inconsistent with the others."""

    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)


def require_columns(path: Path, present: list[str], required: list[str]) -> None:
    missing = [column for column in required if column not in present]
    if missing:
        raise DatasetError(path, f"missing column {missing[0]!r} (has {', '.join(map(repr, present))})")
