r"""Token dropout: in training, whole real tokens are hidden from the attention that reads them.

Each real token is dropped independently with probability $p$; a row whose real tokens would all be
dropped keeps the one with the largest draw (uniform among them), so that dropout thins a set and never
empties it. A dropped token gets no attention weight and pools nothing; where a module also computes an
output *for* each token (a query, a token of the fused set), the dropped token's own output is still
computed and returned. Nothing is rescaled: a softmax renormalises over the kept tokens by itself.

Axis legend: ``*`` leading dims, ``T`` tokens.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["drop_tokens"]


def drop_tokens(mask: Tensor | None, rate: float, leading: Sequence[int], count: int,
                device: torch.device) -> Tensor:  # fmt: skip
    """The tokens kept, a bool ``(*leading, count)`` mask: ``mask`` (``None``: every token real) with
    each real token dropped with probability ``rate``, at least one kept per row that has a real one."""
    draws = torch.rand((*leading, count), device=device)
    kept = draws >= rate
    if mask is not None:
        kept = kept & mask
        draws = torch.where(mask, draws, -1.0)  # a padded token is never the one a row keeps
    rescued = F.one_hot(draws.argmax(-1), count).bool()
    if mask is not None:
        rescued = rescued & mask  # a row with no real token stays empty
    return kept | (rescued & ~kept.any(-1, keepdim=True))
