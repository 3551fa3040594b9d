r"""The layer normalisations the attention peers use: torch's, and MCAN's.

MCAN's is $a \odot (x - \mu) / (\sigma + \epsilon) + b$ with $\sigma$ the *unbiased* standard deviation
and $\epsilon = 10^{-6}$ added to it; torch's divides by $\sqrt{\sigma^2_{\text{biased}} + \epsilon}$ with
$\epsilon = 10^{-5}$. The two differ by more than rounding, so a checkpoint trained with one is
reproduced only with the same one.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["LAYERNORMS", "UnbiasedLayerNorm", "layer_norm"]

LAYERNORMS = ("torch", "mcan")


class UnbiasedLayerNorm(nn.Module):
    """MCAN's layer norm: ``weight * (x - mean) / (std_unbiased + eps) + bias`` over the last dim."""

    def __init__(
        self,
        dim: int,
        eps: float = 1e-6,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim, device=device, dtype=dtype))
        self.bias = nn.Parameter(torch.zeros(dim, device=device, dtype=dtype))

    def forward(self, x: Tensor) -> Tensor:
        mean = x.mean(-1, keepdim=True)
        std = x.std(-1, keepdim=True)  # unbiased, as MCAN's
        return self.weight * (x - mean) / (std + self.eps) + self.bias


def layer_norm(
    kind: str, dim: int, device: torch.device | str | None, dtype: torch.dtype | None
) -> nn.Module:
    """``nn.LayerNorm(dim)`` for ``"torch"``, `UnbiasedLayerNorm` for ``"mcan"``."""
    if kind == "mcan":
        return UnbiasedLayerNorm(dim, device=device, dtype=dtype)
    return nn.LayerNorm(dim, device=device, dtype=dtype)
