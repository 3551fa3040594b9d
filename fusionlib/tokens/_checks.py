"""Input checks of the token modules: shapes, widths and masks, with errors naming the argument."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from .._validation import check_mask_broadcasts
from ._masks import token_mask

__all__ = ["check_tokens", "check_token_pair"]


def check_tokens(owner: str, name: str, tokens: Any, width: int) -> Tensor:
    """``tokens`` if it is a tensor ``(*, T, width)``."""
    if not isinstance(tokens, Tensor) or tokens.dim() < 2 or tokens.shape[-1] != width:
        received = f"shape {tuple(tokens.shape)}" if isinstance(tokens, Tensor) else type(tokens).__name__
        raise ValueError(f"{owner}: {name} must have shape (*, tokens, {width}), got {received}")
    return tokens


def check_token_pair(
    owner: str,
    dims: tuple[int, int],
    x: Any,
    y: Any,
    x_mask: Tensor | None,
    y_mask: Tensor | None,
    x_lengths: Tensor | None,
    y_lengths: Tensor | None,
    names: tuple[str, str] = ("x", "y"),
) -> tuple[Tensor | None, Tensor | None]:
    """Check two token sets ``(*, N, dims[0])`` and ``(*, M, dims[1])`` whose leading dims broadcast, and
    return their bool masks (``None`` where a side has neither a mask nor lengths)."""
    x = check_tokens(owner, names[0], x, dims[0])
    y = check_tokens(owner, names[1], y, dims[1])
    try:
        leading = torch.broadcast_shapes(x.shape[:-2], y.shape[:-2])
    except RuntimeError:
        raise ValueError(
            f"{owner}: the leading dims of {names[0]} {tuple(x.shape[:-2])} and {names[1]} "
            f"{tuple(y.shape[:-2])} do not broadcast"
        ) from None
    masks = []
    for name, tokens, mask, lengths in ((names[0], x, x_mask, x_lengths), (names[1], y, y_mask, y_lengths)):
        checked = token_mask(owner, f"{name}_mask", mask, lengths, tokens.shape[-2])
        if checked is not None:
            check_mask_broadcasts(owner, f"{name}_mask", checked, leading, f"{names[0]} and {names[1]}")
        masks.append(checked)
    return masks[0], masks[1]
