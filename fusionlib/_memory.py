"""Refuse, before allocating, a fusion whose parameters cannot fit in the memory of their device.

torch's allocator would fail with a message that names neither the fusion nor the option (or, on Linux
with overcommit, succeed and let the initialisation be killed); the closed-form ``num_parameters`` knows
the size beforehand, so the fusion can say which hyperparameter makes it too large.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import torch

from ._validation import as_int

__all__ = ["available_bytes", "check_fits"]

_SMALL_BYTES = 1 << 28
"""Below 256 MiB no fusion is refused, so building a small fusion reads no memory statistics."""


def available_bytes(device: torch.device) -> int | None:
    """Free memory on ``device`` in bytes, or ``None`` where it is unknown (and nothing is refused)."""
    if device.type == "cpu":
        return _available_host_bytes()
    if device.type == "cuda" and torch.cuda.is_available():
        free, _ = torch.cuda.mem_get_info(device)
        return int(free)
    return None


def _available_host_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:  # other POSIX systems: the physical memory
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _human(size: float) -> str:
    """``size`` bytes in the largest binary unit that keeps it at or above 1 (callers pass >= 256 MiB)."""
    units = ("bytes", "KiB", "MiB", "GiB", "TiB")
    power = 0
    while size >= 1024 and power < len(units) - 1:
        size /= 1024
        power += 1
    return f"{size:.1f} {units[power]}"


def _halved_variants(
    input_dims: tuple[int, ...], output_dim: int, hp: dict[str, Any]
) -> list[tuple[str, int, tuple[tuple[int, ...], int, dict[str, Any]]]]:
    """Each size of at least 2, with the sizes the fusion would have if it were halved."""
    variants = []
    if output_dim > 1:
        variants.append(("output_dim", output_dim, (input_dims, output_dim // 2, hp)))
    for index, dim in enumerate(input_dims):
        if dim > 1:
            dims = (*input_dims[:index], dim // 2, *input_dims[index + 1 :])
            variants.append((f"input_dims[{index}]", dim, (dims, output_dim, hp)))
    for name, value in hp.items():
        number = as_int(value)
        if number is not None and number > 1:
            variants.append((name, number, (input_dims, output_dim, {**hp, name: number // 2})))
    return variants


def _largest_contributor(
    count: Callable[..., int], input_dims: tuple[int, ...], output_dim: int, hp: dict[str, Any], total: int
) -> tuple[str, int, float] | None:
    """The size the parameter count grows fastest with: ``(name, value, factor)``, ``factor`` what halving
    it divides the count by. Sizes are compared by the count's degree in them, ``log factor / log(v /
    (v // 2))`` (halving 5 gives 2, a ratio of 2.5, which is no reason to blame it over a size that
    halves exactly), and among equal degrees the largest size is named."""
    best: tuple[str, int, float] | None = None
    best_key = (0.0, 0)
    for name, value, (dims, out, options) in _halved_variants(input_dims, output_dim, hp):
        try:
            smaller = count(dims, out, **options)
        except (TypeError, ValueError):  # halving broke a constraint (chunks > mm_dim, say)
            continue
        factor = total / max(smaller, 1)
        degree = round(math.log(max(factor, 1.0)) / math.log(value / (value // 2)), 6)
        if best is None or (degree, value) > best_key:
            best, best_key = (name, value, factor), (degree, value)
    return best


def check_fits(
    cls: type,
    input_dims: tuple[int, ...],
    output_dim: int,
    hyperparameters: dict[str, Any],
    device: torch.device | str | None,
    dtype: torch.dtype | None,
) -> None:
    """``ValueError`` naming the fusion, the hyperparameter and the sizes, if the parameters cannot fit."""
    target = torch.device(device) if device is not None else torch.get_default_device()
    if target.type == "meta":
        return
    try:
        count = cls.num_parameters(input_dims, output_dim, **hyperparameters)  # type: ignore[attr-defined]
    except NotImplementedError:
        return
    dtype = dtype or torch.get_default_dtype()
    size = count * dtype.itemsize
    if size < _SMALL_BYTES:
        return
    free = available_bytes(target)
    if free is None or size <= free:
        return
    owner = cls.__name__
    culprit = _largest_contributor(cls.num_parameters, input_dims, output_dim, hyperparameters, count)  # type: ignore[attr-defined]
    blame = ""
    if culprit is not None:
        name, value, factor = culprit
        blame = f"; the size comes mostly from {name}={value} (halving it divides the size by {factor:.1f})"
    raise ValueError(
        f"{owner}: {count:,} parameters need {size:,} bytes ({_human(size)}) in "
        f"{dtype}, more than the {free:,} bytes ({_human(free)}) "
        f"available on {target}{blame}. Build it with device='meta' to inspect it without allocating."
    )
