"""Hypothesis strategies for token sets: padded batches with masks, for property tests of token models.

A property test of a model that fuses token sets draws the sets and their masks, padding included, and
checks what must hold whatever the padding holds:

```python
import torch
from hypothesis import given
from fusionlib.testing import token_batches
import fusionlib as fl

attention = fl.CrossAttention(12, 8, dim=16, heads=2, dropout=0.0).eval()

@given(token_batches((12, 8), dtype=torch.float32))
def test_padding_changes_no_real_token(batch):
    (x, context), (x_mask, context_mask) = batch.sets, batch.masks
    out = attention(x, context, x_mask, context_mask)
    again = attention(*batch.repadded(1e4), x_mask, context_mask)  # other values in every padded slot
    assert torch.equal(out[x_mask], again[x_mask])
```
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from hypothesis import strategies as st
from torch import Tensor

__all__ = ["TokenBatch", "mask_forms", "token_batches"]

Draw = Callable[[st.SearchStrategy[Any]], Any]
PADDINGS = ("right", "anywhere")


@dataclass(frozen=True)
class TokenBatch:
    """Padded token sets and their masks.

    Attributes:
        sets: one ``(B, T_i, widths[i])`` tensor per set; the values at padded positions are drawn too.
        masks: one ``(B, T_i)`` bool tensor per set, True at a real token.
    """

    sets: tuple[Tensor, ...]
    masks: tuple[Tensor, ...]

    def lengths(self) -> tuple[Tensor, ...]:
        """The real tokens of each row, ``(B,)`` int64 per set (with right padding, the form
        ``lengths=`` takes)."""
        return tuple(mask.sum(-1) for mask in self.masks)

    def repadded(self, value: float, seed: int = 0) -> tuple[Tensor, ...]:
        """The sets with every padded position replaced: by ``value``, or by standard-normal draws of that
        scale when ``value`` is not NaN (``seed`` picks them); the real tokens untouched."""
        generator = torch.Generator().manual_seed(seed)
        out = []
        for x, mask in zip(self.sets, self.masks):
            if value != value:  # NaN
                fill = torch.full_like(x, float("nan"))
            else:
                fill = value * torch.randn(x.shape, generator=generator, dtype=torch.float64).to(x.dtype)
            out.append(torch.where(mask.unsqueeze(-1), x, fill))
        return tuple(out)


def token_batches(
    widths: Sequence[int],
    *,
    max_batch: int = 3,
    max_tokens: int = 6,
    padding: str = "right",
    empty_rows: bool = True,
    padding_value: float | None = None,
    dtype: torch.dtype = torch.float64,
) -> st.SearchStrategy[TokenBatch]:
    """`TokenBatch` es of one set per width: 1..``max_batch`` rows and 1..``max_tokens`` token slots per
    set (each set its own count), each row with its own number of real tokens.

    Args:
        widths: the token width of each set.
        padding: ``"right"``: a row's real tokens first, then padding (what ``lengths=`` describes);
            ``"anywhere"``: any pattern of real and padded positions.
        empty_rows: rows with no real token at all are drawn too (a sample without an image).
        padding_value: what the padded positions hold: ``None`` standard-normal values like the real
            tokens (a mask is then the only way to tell them apart), or that value (``float("nan")`` for a
            model that must never read padding).
        dtype: the sets' dtype.
    """
    if padding not in PADDINGS:
        raise ValueError(f"token_batches: padding must be one of {PADDINGS}, got {padding!r}")
    sizes = tuple(int(width) for width in widths)
    if not sizes or any(width < 1 for width in sizes):
        raise ValueError(f"token_batches: widths must be positive ints, one per set, got {list(widths)}")
    if max_batch < 1 or max_tokens < 1:
        raise ValueError(
            f"token_batches: max_batch and max_tokens must be >= 1, got {max_batch}, {max_tokens}"
        )
    return _token_batches(sizes, max_batch, max_tokens, padding, empty_rows, padding_value, dtype)


@st.composite
def _token_batches(
    draw: Draw,
    widths: tuple[int, ...],
    max_batch: int,
    max_tokens: int,
    padding: str,
    empty_rows: bool,
    padding_value: float | None,
    dtype: torch.dtype,
) -> TokenBatch:
    rows = draw(st.integers(1, max_batch))
    seed = draw(st.integers(0, 2**31 - 1))
    generator = torch.Generator().manual_seed(seed)
    sets, masks = [], []
    for width in widths:
        slots = draw(st.integers(1, max_tokens))
        least = 0 if empty_rows else 1
        if padding == "right":
            counts = draw(st.lists(st.integers(least, slots), min_size=rows, max_size=rows))
            mask = torch.arange(slots) < torch.tensor(counts)[:, None]
        else:
            cells = draw(st.lists(st.booleans(), min_size=rows * slots, max_size=rows * slots))
            mask = torch.tensor(cells).reshape(rows, slots)
            if not empty_rows:
                mask[:, 0] |= ~mask.any(-1)  # at least one real token in each row
        x = torch.randn(rows, slots, width, generator=generator, dtype=torch.float64).to(dtype)
        if padding_value is not None:
            x = torch.where(mask.unsqueeze(-1), x, torch.tensor(padding_value, dtype=dtype))
        sets.append(x)
        masks.append(mask)
    return TokenBatch(tuple(sets), tuple(masks))


def mask_forms(mask: Tensor) -> st.SearchStrategy[Tensor]:
    """The same mask in each form fusionlib's token modules take: bool, or integers of 0 and 1 (Hugging
    Face's attention masks). Shape: ``mask (B, T)`` bool -> the same values as bool or int64."""
    if not isinstance(mask, Tensor) or mask.dtype != torch.bool:
        raise TypeError(f"mask_forms: mask must be a bool tensor, got {type(mask).__name__}")
    return st.sampled_from([mask, mask.long(), mask.int()])
