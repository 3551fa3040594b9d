"""Options shared by the commands: argparse types that validate a value where it is parsed (so the error
names the option), and the data source options."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

__all__ = ["SOURCES", "add_data_options", "non_negative_int", "positive_float", "positive_int"]

# The real datasets are read from the layouts their releases use (see docs/driving.md); neither can be
# downloaded here.
SOURCES = ("synthetic", "hdd", "bddx")


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_int(text: str) -> int:
    """An integer of at least 1."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """An integer of at least 0 (seeds, indices)."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {value}")
    return value


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive_float(text: str) -> float:
    """A finite number above 0 (learning rates, durations): not 0, negative, inf or nan."""
    value = _number(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number above 0, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """A finite number of at least 0 (loss weights): not negative, inf or nan."""
    value = _number(text)
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number of at least 0, got {text}")
    return value


def unit_fraction(text: str) -> float:
    """A number in [0, 1] (shares); nan is refused."""
    value = _number(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {text}")
    return value


def add_data_options(group: argparse._ArgumentGroup, text: str) -> None:
    """``--data`` and ``--data-dir``, shared by every command; ``text`` says which sources it reads."""
    group.add_argument("--data", default="synthetic", choices=SOURCES, help=text)
    group.add_argument("--data-dir", type=Path, help="folder holding the dataset named by --data")
