r"""Token masks: what every token module accepts, and the masked softmax they all use.

A mask is ``True`` (or 1) for a real token and ``False`` (or 0) for padding, as in Hugging Face's
``attention_mask``; ``lengths=`` is the shortcut for right-padded sequences. A mask is never inferred
from the features (a real token may be all zeros).

What padding must not do, and how it is prevented here:

- change an output: padded features are replaced by zeros before any product (`zero_padding`), so their
  values, NaN and inf included, reach nothing and get zero gradient;
- take attention weight: the scores of padded positions are replaced, out of place, by the dtype's lowest
  finite value and the softmax is multiplied by the mask, so each padded weight is exactly 0;
- turn an empty row into NaN or into the padding's average: a row with no valid position gets weights
  0 everywhere (a softmax over the lowest finite value is finite, then the mask zeroes it), so what it
  pools is exactly 0, with finite gradients.

Axis legend: ``*`` leading dims, ``T`` tokens.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = ["lengths_mask", "masked_softmax", "pair_mask", "token_mask", "zero_padding"]

_LOW_PRECISION = (torch.float16, torch.bfloat16)


def lengths_mask(lengths: Tensor, count: int) -> Tensor:
    """``(*,)`` integer lengths -> ``(*, count)`` bool mask, True on the first ``lengths`` positions."""
    return torch.arange(count, device=lengths.device) < lengths.unsqueeze(-1)


def token_mask(
    owner: str,
    name: str,
    mask: Tensor | None,
    lengths: Tensor | None,
    count: int,
    lengths_name: str | None = None,
) -> Tensor | None:
    """``mask`` or ``lengths`` as a bool ``(*, count)`` mask (``None`` when neither is given: every token
    is real), with errors naming ``owner``, the argument (``name``, and ``lengths_name`` for the lengths:
    by default ``name`` with ``mask`` replaced by ``lengths``) and what it received.

    ``mask``: bool, or an integer tensor of 0 and 1; ``lengths``: an integer tensor ``(*,)`` of values in
    ``[0, count]``. Giving both is an error (they could disagree).
    """
    lengths_name = _lengths_name(name) if lengths_name is None else lengths_name
    if mask is not None and lengths is not None:
        raise ValueError(f"{owner}: give {name} or {lengths_name}, not both")
    if lengths is not None:
        return _from_lengths(owner, lengths_name, lengths, count)
    if mask is None:
        return None
    if not isinstance(mask, Tensor) or mask.is_floating_point() or mask.is_complex():
        received = f"dtype {mask.dtype}" if isinstance(mask, Tensor) else type(mask).__name__
        raise TypeError(
            f"{owner}: {name} must be a bool tensor or an integer tensor of 0 and 1 (True: a real token), "
            f"got {received}"
        )
    if mask.dim() == 0 or mask.shape[-1] != count:
        raise ValueError(f"{owner}: {name} must have shape (*, {count}), got {tuple(mask.shape)}")
    if mask.dtype == torch.bool:
        return mask
    if _values_readable(mask) and bool(((mask != 0) & (mask != 1)).any()):
        raise ValueError(
            f"{owner}: {name} must hold only 0 and 1, got values {sorted(mask.unique().tolist())}"
        )
    return mask != 0


def _from_lengths(owner: str, name: str, lengths: Tensor, count: int) -> Tensor:
    if not isinstance(lengths, Tensor) or lengths.is_floating_point() or lengths.dtype == torch.bool:
        received = f"dtype {lengths.dtype}" if isinstance(lengths, Tensor) else type(lengths).__name__
        raise TypeError(f"{owner}: {name} must be an integer tensor of shape (*,), got {received}")
    if _values_readable(lengths) and lengths.numel() and bool(((lengths < 0) | (lengths > count)).any()):
        raise ValueError(
            f"{owner}: {name} must be in [0, {count}] (the number of tokens), got values from "
            f"{int(lengths.min())} to {int(lengths.max())}"
        )
    return lengths_mask(lengths, count)


def _values_readable(tensor: Tensor) -> bool:
    """Whether a check may read ``tensor``'s values: not in a compiled graph (a data-dependent branch
    would break it) nor on the ``meta`` device (which holds none)."""
    return not torch.compiler.is_compiling() and tensor.device.type != "meta"


def _lengths_name(mask_name: str) -> str:
    """``x_mask`` -> ``x_lengths``; ``mask`` -> ``lengths``."""
    return mask_name[: -len("mask")] + "lengths"


def zero_padding(tokens: Tensor, mask: Tensor | None) -> Tensor:
    """``tokens (*, T, D)`` with padded tokens replaced by zeros (out of place: no in-place write that an
    exporter or autograd could trip on); ``mask (*, T)`` broadcasts with the tokens' leading dims."""
    return tokens if mask is None else torch.where(mask.unsqueeze(-1), tokens, 0)


def pair_mask(x_mask: Tensor | None, y_mask: Tensor | None) -> Tensor | None:
    """``(*, N)`` and ``(*, M)`` -> ``(*, N, M)``: True where both tokens are real (``None`` if neither
    side has a mask)."""
    rows = None if x_mask is None else x_mask.unsqueeze(-1)
    columns = None if y_mask is None else y_mask.unsqueeze(-2)
    if rows is None or columns is None:
        return rows if columns is None else columns
    return rows & columns


def masked_softmax(
    scores: Tensor, mask: Tensor | None, dim: int | Sequence[int], *, zero_empty: bool = True
) -> Tensor:
    r"""Softmax over ``dim`` (one dim, or several trailing dims taken jointly) where ``mask`` is True.

    $$a_k = \frac{m_k\, e^{s_k}}{\sum_l m_l\, e^{s_l}}$$

    Exactly 0 where ``mask`` is False, and 0 over a whole slice with no True (instead of the NaN of a
    softmax over nothing). ``mask`` broadcasts to ``scores``. In float16 and bfloat16 the exponentials and
    their sum are taken in float32 and the result cast back.

    With ``zero_empty=False`` a slice with no True keeps the finite uniform weights of its fill (one
    product fewer): for weights that only pool values already zeroed on padding, whose sum is then 0.
    A slice with a True has exactly 0 on its padding either way (``exp`` of the lowest finite value
    minus a real score underflows to 0).
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    dtype = scores.dtype
    if dtype in _LOW_PRECISION:
        scores = scores.float()
    if mask is not None:
        # The lowest finite value, not -inf: a fully masked slice then has a finite softmax (and gradient),
        # which the product with the mask sets to exactly 0.
        scores = torch.where(mask, scores, torch.finfo(scores.dtype).min)
    weights = torch.softmax(scores, dims[0]) if len(dims) == 1 else _joint_softmax(scores, dims)
    if mask is not None and zero_empty:
        weights = weights * mask
    return weights if weights.dtype == dtype else weights.to(dtype)


def _joint_softmax(scores: Tensor, dims: tuple[int, ...]) -> Tensor:
    """Softmax over several trailing dims at once: flattened into one, then viewed back."""
    rank = scores.dim()
    positions = sorted(d % rank for d in dims)
    if positions != list(range(rank - len(dims), rank)):
        raise ValueError(
            f"masked_softmax: joint dims must be the trailing dims, got {list(dims)} for rank {rank}"
        )
    flat = scores.flatten(positions[0])
    return torch.softmax(flat, -1).view(scores.shape)
