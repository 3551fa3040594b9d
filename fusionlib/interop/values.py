"""Checks of single reference option values, each error naming the class and the option."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from .._validation import as_int
from ..layers import ACTIVATIONS
from .dialects import Dialect, ReferenceType
from .errors import InteropError

__all__ = ["activation", "dimensions", "dropout", "flag", "positive_int", "where"]


def where(ref: ReferenceType, name: str) -> str:
    """How an error names an option: ``"Block option 'mm_dim'"``."""
    return f"{ref.class_name} option {name!r}"


def positive_int(ref: ReferenceType, name: str, value: Any) -> int:
    """A size: an integer (a Python or numpy int, not a bool) of at least 1."""
    number = as_int(value)
    if number is None or number < 1:
        raise InteropError(f"{where(ref, name)} must be a positive int, got {value!r}")
    return number


def flag(ref: ReferenceType, name: str, value: Any) -> bool:
    """``shared``, ``normalize``: a bool, as the reference's YAML files give it."""
    if not isinstance(value, bool):
        raise InteropError(f"{where(ref, name)} must be a bool, got {value!r}")
    return value


def dropout(ref: ReferenceType, name: str, value: Any) -> float:
    """A dropout probability that fusionlib accepts, in [0, 1)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise InteropError(f"{where(ref, name)} must be a float in [0, 1), got {value!r}")
    if not 0.0 <= value < 1.0:
        raise InteropError(f"{where(ref, name)} must be in [0, 1) for fusionlib, got {value!r}")
    return float(value)


def activation(ref: ReferenceType, name: str, value: Any, *, optional: bool = True) -> str | None:
    """An activation name fusionlib has; with ``optional`` a falsy value means none."""
    # The reference looks the name up in torch.nn.functional and skips a falsy one.
    if optional and not value:
        return None
    if not isinstance(value, str) or value not in ACTIVATIONS:
        choices = ", ".join(map(repr, ACTIVATIONS))
        off = " (or None for no activation)" if optional else ""
        if value is None:
            raise InteropError(
                f"{where(ref, name)}=None: the reference applies it between its layers and cannot run "
                f"without one; use one of {choices}"
            )
        raise InteropError(
            f"{where(ref, name)}={value!r} is not an elementwise activation of torch.nn.functional; "
            f"use one of {choices}{off}"
        )
    return value


def dimensions(spec_ref: ReferenceType, value: Any, source: Dialect) -> list[int]:
    """ConcatMLP's hidden widths; MMF and ConfigILM read ``None`` as ``[500, 500]``."""
    if value is None and source.name != "block":
        return [500, 500]
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise InteropError(f"{where(spec_ref, 'dimensions')} must be a list of ints, got {value!r}")
    return [positive_int(spec_ref, f"dimensions[{i}]", d) for i, d in enumerate(value)]
