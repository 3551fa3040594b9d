"""The checks of a call's inputs against a fusion's ``input_dims``, with errors that name the input."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import torch
from torch import Tensor

from ._names import labels

__all__ = ["check_each", "dtype_mismatch", "labelled_dtype_mismatch"]


def check_each(
    owner: str, input_dims: Sequence[int], inputs: Sequence[Any], names: Sequence[str] | None = None
) -> None:
    """The count, each input's type and last dimension, then whether the leading dims broadcast; each
    refusal names the input (by its name where the fusion declared names), the expected and the
    received value."""
    if len(inputs) != len(input_dims):
        declared = list(input_dims) if names is None else dict(zip(names, input_dims))
        raise ValueError(
            f"{owner}: expected {len(input_dims)} inputs (input_dims={declared}), got {len(inputs)}"
        )
    # This runs on every call the fast check does not take: one cheap pass; the messages and
    # broadcast_shapes only when it fails.
    first = None
    same = True
    for x, dim in zip(inputs, input_dims):
        if not isinstance(x, Tensor) or not x.shape or x.shape[-1] != dim:
            _raise_input_error(owner, input_dims, inputs, names)
        if first is None:
            first = x.shape[:-1]
        elif same and x.shape[:-1] != first:
            same = False
    if same:
        return
    try:
        torch.broadcast_shapes(*(x.shape[:-1] for x in inputs))
    except RuntimeError:
        raise ValueError(
            f"{owner}: the leading dims of the inputs must broadcast, got shapes "
            f"{[tuple(x.shape) for x in inputs]}"
        ) from None


def _raise_input_error(
    owner: str, input_dims: Sequence[int], inputs: Sequence[Any], names: Sequence[str] | None
) -> None:
    """The error of the first input that is not a tensor of the right last dimension."""
    for index, (label, x, dim) in enumerate(zip(labels(names, len(input_dims)), inputs, input_dims)):
        if x is None:
            raise ValueError(
                f"{owner}: {label} is None; an absent input needs the fusion built with "
                "missing_inputs=True (fl.create(..., missing_inputs=True))"
            )
        if not isinstance(x, Tensor):
            raise TypeError(f"{owner}: {label} must be a Tensor, got {type(x).__name__}")
        if x.dim() == 0 or x.shape[-1] != dim:
            key = index if names is None else repr(names[index])
            raise ValueError(
                f"{owner}: {label} must have last dimension {dim} (input_dims[{key}]), "
                f"got shape {tuple(x.shape)}"
            )


def dtype_mismatch(fusion: Any, inputs: Sequence[Any]) -> str | None:
    """Why a call failed, where an input's dtype is not the fusion's (torch's own error names neither the
    input nor the fix), else ``None``. Run after the call raised, so that a valid call pays nothing."""
    names = getattr(fusion, "input_names", None)
    return labelled_dtype_mismatch(fusion, zip(labels(names, len(inputs)), inputs))


def _autocast_enabled(device_type: str) -> bool:
    try:
        return torch.is_autocast_enabled(device_type)
    except RuntimeError:  # a device with no autocast (meta)
        return False


def labelled_dtype_mismatch(
    module: Any, inputs: Iterable[tuple[str, Any]], kind: str = "fusion"
) -> str | None:
    """`dtype_mismatch` for ``(label, input)`` pairs: the first floating-point or integer tensor whose
    dtype is not the ``module``'s parameters' (a ``kind`` such as ``"fusion"`` or ``"token module"``)."""
    parameter = next(module.parameters(), None)
    if parameter is None or _autocast_enabled(parameter.device.type):
        return None
    for label, x in inputs:
        if isinstance(x, Tensor) and x.dtype != parameter.dtype:
            owner, wanted = type(module).__name__, parameter.dtype
            if not x.is_floating_point():
                return f"{owner}: {label} has dtype {x.dtype}; {kind}s take floating-point inputs (x.to({wanted}))"
            return (
                f"{owner}: {label} has dtype {x.dtype}, the {kind}'s parameters {wanted}; convert the inputs "
                f"(x.to({wanted})) or the {kind} ({kind.split()[-1]}.to({x.dtype}))"
            )
    return None
