"""The checks of the benchmark commands' numbers, shared by ``fusionlib-bench`` and ``fusionlib-bench
tokens``: argparse types that refuse what would crash or time forever, and the refusal of a batch whose
inputs alone cannot fit in memory, before anything is allocated."""

from __future__ import annotations

import argparse
import math

import torch

from .._memory import _human, available_bytes

__all__ = ["check_inputs_fit", "positive_int", "positive_odd_int", "positive_seconds"]


def positive_int(text: str) -> int:
    """An integer of at least 1 (a batch size, a thread count)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number of at least 1, got {text!r}")
    return value


def positive_odd_int(text: str) -> int:
    """An odd integer of at least 1 (rounds whose median is one of them)."""
    value = positive_int(text)
    if value % 2 == 0:
        raise argparse.ArgumentTypeError(f"must be odd (the median round is reported), got {text!r}")
    return value


def positive_seconds(text: str) -> float:
    """A finite number of seconds above 0 (``nan`` and ``inf`` would time forever, 0 or less never)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds above 0, got {text!r}")
    return value


def check_inputs_fit(what: str, elements: int, dtype: torch.dtype) -> None:
    """``ValueError`` naming ``what`` (``"--batch 1000000000 (vqa36)"``) when ``elements`` values of
    ``dtype`` (a case's inputs, which the step needs at the least) exceed this machine's
    free memory: refused before the allocation, whose own failure names neither."""
    size = elements * torch.empty((), dtype=dtype).element_size()
    free = available_bytes(torch.device("cpu"))
    if free is not None and size > free:
        raise ValueError(
            f"{what}: its inputs alone need {_human(size)}, more than the {_human(free)} of "
            "memory free here; choose a smaller batch"
        )
