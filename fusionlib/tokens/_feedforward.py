"""The position-wise feed-forward block of the attention layers: ``Linear(d, m·d) → act → Dropout →
Linear(m·d, d)`` (MCAN's FFN, MulT's and the Transformer's)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..layers import ACTIVATIONS

__all__ = ["FeedForward"]


class FeedForward(nn.Module):
    """``(*, dim) -> (*, dim)`` through ``mult · dim`` hidden features.

    Attributes:
        expand: ``nn.Linear(dim, mult * dim)``; contract: ``nn.Linear(mult * dim, dim)``.
    """

    def __init__(
        self,
        dim: int,
        mult: int = 4,
        dropout: float = 0.0,
        activation: str = "relu",
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.dropout, self.activation = dropout, activation
        self.expand = nn.Linear(dim, mult * dim, device=device, dtype=dtype)
        self.contract = nn.Linear(mult * dim, dim, device=device, dtype=dtype)

    def forward(self, x: Tensor) -> Tensor:
        hidden = ACTIVATIONS[self.activation](self.expand(x))
        return self.contract(F.dropout(hidden, self.dropout, self.training) if self.dropout else hidden)
