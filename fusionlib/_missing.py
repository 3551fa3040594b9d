r"""Absent inputs: which inputs a call has, per sample, and modality dropout.

A fusion built with ``missing_inputs=True`` accepts ``None`` for an input absent from the whole batch and
``present=``, a bool tensor broadcastable to ``(*, n)``, for inputs absent from some samples. Each fusion
then decides what an absent input becomes (`fusionlib.Fusion.fuse_absent`): a learned placeholder, or its
exact exclusion where the math has one. Either way the values at an absent position are never read:
they are replaced (``torch.where``) before any arithmetic, so a NaN there changes nothing, forward or
backward.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from ._validation import check_mask_broadcasts

__all__ = ["column", "drop_inputs", "presence", "zero_absent"]


def presence(
    owner: str, inputs: Sequence[Tensor | None], present: Any, input_dims: Sequence[int]
) -> tuple[list[Tensor], Tensor]:
    """The inputs with each ``None`` replaced by zeros of its size, and the mask ``(*, n)`` of the
    present ones (a ``None`` input is absent everywhere, whatever ``present`` says)."""
    count = len(input_dims)
    if len(inputs) != count:
        raise ValueError(
            f"{owner}: expected {count} inputs (input_dims={list(input_dims)}), got {len(inputs)}"
        )
    given = [x for x in inputs if isinstance(x, Tensor)]
    if not given:
        raise ValueError(f"{owner}: every input is None; at least one must be a tensor")
    like = given[0]
    filled = [like.new_zeros(dim) if x is None else x for x, dim in zip(inputs, input_dims)]
    columns = torch.tensor([x is not None for x in inputs], device=like.device)
    if present is None:
        return filled, columns
    if not isinstance(present, Tensor) or present.dtype != torch.bool:
        kind = f"dtype {present.dtype}" if isinstance(present, Tensor) else type(present).__name__
        raise TypeError(f"{owner}: present must be a bool tensor of shape (*, {count}), got {kind}")
    if present.dim() == 0 or present.shape[-1] != count:
        raise ValueError(
            f"{owner}: present must have shape (*, {count}), one column per input, got {tuple(present.shape)}"
        )
    _check_broadcast(owner, present, given)
    return filled, present & columns


def _check_broadcast(owner: str, present: Tensor, given: Sequence[Tensor]) -> None:
    """``present``'s leading dims broadcast with the inputs' (when theirs do: if not, the input check names
    them)."""
    try:
        leading = torch.broadcast_shapes(*(x.shape[:-1] for x in given))
    except RuntimeError:
        return
    check_mask_broadcasts(owner, "present", present, leading, "the inputs")


def drop_inputs(mask: Tensor, batch_shape: Sequence[int], probability: float) -> Tensor:
    """Modality dropout: each input of each sample made absent with ``probability`` (independently).

    Shape: ``mask`` broadcastable to ``(*batch_shape, n)`` -> ``(*batch_shape, n)``.
    """
    full = mask.expand(*torch.broadcast_shapes(tuple(batch_shape), mask.shape[:-1]), mask.shape[-1])
    keep = torch.rand(full.shape, device=mask.device) >= probability
    return full & keep


def column(mask: Tensor, index: int) -> Tensor:
    """Whether input ``index`` is present, as ``(*, 1)``: broadcasts against ``(*, features)``."""
    return mask[..., index : index + 1]


def zero_absent(inputs: Sequence[Tensor], present: Tensor) -> list[Tensor]:
    """Each input with its absent samples replaced by zeros (``torch.where``: whatever was there, NaN
    included, is never read)."""
    return [torch.where(column(present, index), x, 0) for index, x in enumerate(inputs)]
