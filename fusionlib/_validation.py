"""Argument checks shared by every fusion.

Each check raises ``TypeError`` or ``ValueError`` naming the owner, the argument, the value received and
what is allowed, and returns the normalised value so constructors can write ``x = check_...(...)``.
"""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

__all__ = [
    "check_activation",
    "check_bool",
    "check_choice",
    "check_dims",
    "check_dtype",
    "check_input_dims",
    "check_mask_broadcasts",
    "check_positive_int",
    "check_probability",
]


def _describe(value: Any) -> str:
    return f"{value!r} (type {type(value).__name__})"


def describe_mask(name: str, value: Any) -> str:
    """What a mask argument that is not a bool tensor is, without printing its values: its type, or its
    dtype and shape, and for a tensor of 0s and 1s (Hugging Face's attention masks) how to convert it."""
    if not isinstance(value, Tensor):
        return f"{type(value).__name__}"
    described = f"a tensor of dtype {str(value.dtype).removeprefix('torch.')} and shape {tuple(value.shape)}"
    if value.dtype != torch.bool and not value.is_complex():
        return f"{described}; a mask of 0 and 1 converts with {name}.bool()"
    return described


def _is_bool(value: Any) -> bool:
    # numpy.bool_ is no subclass of bool; its type (named "bool" in numpy 2, "bool_" before) is how to
    # know it without importing numpy.
    kind = type(value)
    return kind is bool or (kind.__module__ == "numpy" and kind.__name__ in ("bool", "bool_"))


def as_int(value: Any) -> int | None:
    """``value`` as a plain ``int`` if it is integral (``int``, ``numpy.int64``, a 0-d integer tensor:
    anything ``operator.index`` takes), bools excepted; else ``None``."""
    if _is_bool(value):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None


def check_positive_int(owner: str, name: str, value: Any, *, minimum: int = 1) -> int:
    """Return ``value`` as a plain ``int`` if it is integral (not a bool) and at least ``minimum``."""
    number = as_int(value)
    if number is None:
        raise TypeError(f"{owner}: {name} must be an int, got {_describe(value)}")
    if number < minimum:
        raise ValueError(f"{owner}: {name} must be >= {minimum}, got {number}")
    return number


def check_bool(owner: str, name: str, value: Any) -> bool:
    """Return ``value`` as a plain ``bool`` if it is a ``bool`` or a ``numpy.bool_``."""
    if not _is_bool(value):
        raise TypeError(f"{owner}: {name} must be a bool, got {_describe(value)}")
    return bool(value)


def check_probability(owner: str, name: str, value: Any) -> float:
    """Return ``value`` as a plain float if it is a real number in [0, 1) (numpy scalars included)."""
    if _is_bool(value) or not isinstance(value, numbers.Real):
        raise TypeError(f"{owner}: {name} must be a float in [0, 1), got {_describe(value)}")
    probability = float(value)
    if not (0.0 <= probability < 1.0) or math.isnan(probability):
        raise ValueError(f"{owner}: {name} must be in [0, 1), got {value}")
    return probability


def check_choice(owner: str, name: str, value: Any, choices: Sequence[str]) -> str:
    """Return ``value`` if it is one of ``choices``."""
    if value not in choices:
        allowed = ", ".join(repr(choice) for choice in choices)
        raise ValueError(f"{owner}: {name} must be one of {allowed}, got {value!r}")
    return str(value)


def check_activation(owner: str, name: str, value: Any, choices: Sequence[str]) -> str | None:
    """Return ``value`` if it is ``None`` or one of the activation names in ``choices``."""
    if value is None:
        return None
    if not isinstance(value, str) or value not in choices:
        allowed = ", ".join(repr(choice) for choice in (None, *choices))
        raise ValueError(f"{owner}: {name} must be one of {allowed}, got {value!r}")
    return value


def check_dims(owner: str, name: str, value: Any, *, min_length: int = 0) -> tuple[int, ...]:
    """Return ``value`` as a tuple of positive ints, with at least ``min_length`` entries."""
    if hasattr(value, "tolist") and getattr(value, "ndim", None) == 1:
        value = value.tolist()  # a 1-d numpy array or tensor of sizes
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise TypeError(f"{owner}: {name} must be a sequence of ints, got {_describe(value)}")
    dims = tuple(check_positive_int(owner, f"{name}[{index}]", dim) for index, dim in enumerate(value))
    if len(dims) < min_length:
        raise ValueError(
            f"{owner}: {name} must have at least {min_length} entries, got {len(dims)} ({list(dims)})"
        )
    return dims


def check_input_dims(
    owner: str, input_dims: Any, max_inputs: int | None, n_ary: Callable[[], Sequence[str]] = tuple
) -> tuple[int, ...]:
    """Return ``input_dims`` as a tuple of at least two positive ints (at most ``max_inputs``; the error
    names the fusions ``n_ary()`` lists, which take more)."""
    dims = check_dims(owner, "input_dims", input_dims, min_length=2)
    if max_inputs is not None and len(dims) > max_inputs:
        raise ValueError(
            f"{owner}: fuses exactly {max_inputs} inputs, got input_dims={list(dims)} "
            f"({len(dims)} inputs); use an n-ary fusion for more: {', '.join(n_ary())}"
        )
    return dims


def check_dtype(owner: str, dtype: Any) -> torch.dtype | None:
    """``None`` or a floating-point ``torch.dtype`` (as torch's modules take); a string or a numpy dtype
    is refused with the torch spelling of what was meant."""
    if dtype is None or (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        return dtype
    if isinstance(dtype, torch.dtype):
        raise TypeError(f"{owner}: dtype must be a floating-point torch.dtype, got {dtype}")
    name = getattr(dtype, "name", None) or getattr(dtype, "__name__", None) or str(dtype)
    meant = getattr(torch, str(name), None)
    hint = f" (torch.{name})" if isinstance(meant, torch.dtype) else " such as torch.float32"
    raise TypeError(f"{owner}: dtype must be a torch.dtype{hint}, got {_describe(dtype)}")


def check_mask_broadcasts(owner: str, name: str, mask: Tensor, leading: Sequence[int], against: str) -> None:
    """``ValueError`` naming the mask, its shape and the leading dims it must broadcast with, where torch's
    own error would name neither. Shape: ``mask (*, k)``: its leading dims ``*`` against ``leading``."""
    try:
        torch.broadcast_shapes(mask.shape[:-1], tuple(leading))
    except RuntimeError:
        raise ValueError(
            f"{owner}: {name} of shape {tuple(mask.shape)} does not broadcast with {against}: its leading "
            f"dims {tuple(mask.shape[:-1])} against {tuple(leading)}"
        ) from None
