r"""Sinusoidal positions, as MulT (after fairseq) adds them, counted over the real tokens only.

$$E_{p, c} = \sin(p\, \omega_c),\quad E_{p, c + \lfloor d/2 \rfloor} = \cos(p\, \omega_c),\qquad
\omega_c = 10000^{-c / (\lfloor d/2 \rfloor - 1)}$$

for $c < \lfloor d/2 \rfloor$ (a last zero column when $d$ is odd). The real tokens are numbered
$1, 2, \dots$ in order and a padded token gets the zero vector. MulT numbers the tokens whose first
feature is not 0, which miscounts a real token that starts with a zero; here the mask decides.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["sinusoidal_positions"]


def sinusoidal_positions(count: int, dim: int, mask: Tensor | None, *, dtype: torch.dtype,
                         device: torch.device) -> Tensor:  # fmt: skip
    """``(*, count, dim)`` position embeddings (``(count, dim)`` without a mask)."""
    if mask is None:
        positions = torch.arange(1, count + 1, device=device, dtype=dtype)
    else:
        positions = torch.cumsum(mask.to(dtype), -1) * mask  # 1, 2, ... over the real tokens, 0 on padding
    half = dim // 2
    frequencies = torch.exp(
        torch.arange(half, device=device, dtype=dtype) * -(math.log(10000) / max(half - 1, 1))
    )
    angles = positions.unsqueeze(-1) * frequencies
    embedding = torch.cat([torch.sin(angles), torch.cos(angles)], -1)
    if dim % 2:
        embedding = torch.cat([embedding, torch.zeros_like(embedding[..., :1])], -1)
    return embedding if mask is None else embedding * mask.unsqueeze(-1)
