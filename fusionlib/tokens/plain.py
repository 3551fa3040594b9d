"""The token modules as their peers compute them, with the same weights: what the benchmarks time
fusionlib's modules against, and an independent check of their values.

- `PeerBilinearAttention`: BAN's logits by ``einsum`` (ban-vqa's ``BCNet``), or with ``broadcast=True`` by
  forming every pair's ``k·hidden`` features (what scoring each pair with MLB does);
- `PeerBAN`: BAN's glimpses with ban-vqa's ``einsum`` pooling;
- `explicit_attention`: the module with every attention computed as MCAN and MulT write it,
  ``softmax(masked_fill(QKᵀ/√e, -1e9)) V``, instead of ``scaled_dot_product_attention``;
- `PeerSelfAttentionPool`: MCAN's ``AttFlat`` with its ``masked_fill(-1e9)``.

They are given inputs where every row has a real token: a peer's formulation gives NaN or the padding's
average on an empty row, which is not what is being timed.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..layers import ACTIVATIONS
from ._attention import MultiHeadAttention
from ._masks import pair_mask
from .ban import BAN
from .bilinear_attention import BilinearAttention
from .self_attention_pool import SelfAttentionPool

__all__ = [
    "PeerBAN",
    "PeerBilinearAttention",
    "PeerSelfAttentionPool",
    "explicit_attention",
    "plain_formulation",
]

_PEER_FILL = -1e9  # MCAN's and openvqa's fill for a masked score


class PeerBilinearAttention(nn.Module):
    """BAN's attention maps as ban-vqa computes them (3-D inputs, ``einsum``, masked fill, a softmax over
    the flattened pairs); ``broadcast=True`` forms the ``(B, N, M, k·hidden)`` pairs instead."""

    def __init__(self, module: BilinearAttention, broadcast: bool = False) -> None:
        super().__init__()
        self.source, self.broadcast = module, broadcast

    def forward(
        self, x: Tensor, y: Tensor, x_mask: Tensor | None = None, y_mask: Tensor | None = None
    ) -> Tensor:
        module = self.source
        x_hat, y_hat = module.projected(x, "x"), module.projected(y, "y")
        weight, bias = module.glimpse_logits.weight, module.glimpse_logits.bias
        if self.broadcast:
            pairs = x_hat[:, :, None, :] * y_hat[:, None, :, :]  # (B, N, M, C)
            logits = (pairs @ weight.T + bias).permute(0, 3, 1, 2)
        else:
            logits = torch.einsum("gc,bnc,bmc->bgnm", weight, x_hat, y_hat) + bias[None, :, None, None]
        valid = pair_mask(x_mask, y_mask)
        if valid is not None:
            logits = logits.masked_fill(~valid.unsqueeze(1), float("-inf"))
        batch, glimpses, n, m = logits.shape
        return torch.softmax(logits.reshape(batch, glimpses, n * m), -1).view(batch, glimpses, n, m)


class PeerBAN(nn.Module):
    """BAN's glimpse stack as ban-vqa writes it: ``einsum("bnc,bnm,bmc->bc")`` pooling per glimpse."""

    def __init__(self, module: BAN) -> None:
        super().__init__()
        self.source = module
        self.attention = PeerBilinearAttention(module.attention)

    def forward(
        self, x: Tensor, y: Tensor, x_mask: Tensor | None = None, y_mask: Tensor | None = None
    ) -> Tensor:
        module = self.source
        maps = self.attention(x, y, x_mask, y_mask)
        act = ACTIVATIONS[module.activation] if module.activation else (lambda t: t)
        for glimpse, layers in enumerate(module.glimpse_layers):
            x_hat = act(layers.x_projection(x))  # type: ignore[operator]
            y_hat = act(layers.y_projection(y))  # type: ignore[operator]
            pooled = torch.einsum("bnc,bnm,bmc->bc", x_hat, maps[:, glimpse], y_hat)
            pooled = pooled.view(pooled.shape[0], -1, module.k_pool).sum(-1)
            y = y + layers.output(pooled).unsqueeze(1)  # type: ignore[operator]
        if y_mask is not None:
            y = y * y_mask.unsqueeze(-1)
        return y.sum(1) if module.readout == "sum" else y


class _ExplicitAttention(nn.Module):
    """A `MultiHeadAttention`'s weights, its attention computed as MCAN writes it."""

    def __init__(self, module: MultiHeadAttention) -> None:
        super().__init__()
        self.source = module

    def forward(self, x: Tensor, context: Tensor, allowed: Tensor | None, need_weights: bool = False
                ) -> tuple[Tensor, Tensor | None]:  # fmt: skip
        module = self.source
        heads = module.heads

        def split(t: Tensor) -> Tensor:
            return t.view(*t.shape[:-1], heads, -1).transpose(-2, -3)

        q, k, v = split(module.query(x)), split(module.key(context)), split(module.value(context))
        scores = torch.matmul(q, k.transpose(-1, -2)) / q.shape[-1] ** 0.5
        if allowed is not None:
            scores = scores.masked_fill(~allowed, _PEER_FILL)
        weights = F.softmax(scores, -1)
        if module.training and module.dropout:
            weights = F.dropout(weights, module.dropout)
        out = torch.matmul(weights, v).transpose(-2, -3).flatten(-2)
        return module.output(out), weights if need_weights else None


def explicit_attention(module: nn.Module) -> nn.Module:
    """A copy of ``module`` (sharing its parameters) whose every attention is MCAN's explicit one."""
    plain = copy.copy(module)
    plain._modules = dict(module._modules)
    for name, child in list(plain._modules.items()):
        if isinstance(child, MultiHeadAttention):
            plain._modules[name] = _ExplicitAttention(child)
        elif child is not None:
            plain._modules[name] = explicit_attention(child)
    return plain


class PeerSelfAttentionPool(nn.Module):
    """MCAN's ``AttFlat``: ``masked_fill(-1e9)``, softmax over tokens, a weighted sum per glimpse."""

    def __init__(self, module: SelfAttentionPool) -> None:
        super().__init__()
        self.source = module

    def forward(self, tokens: Tensor, mask: Tensor | None = None) -> Tensor:
        module = self.source
        hidden = F.relu(module.score_hidden(tokens))
        if module.training and module.dropout:
            hidden = F.dropout(hidden, module.dropout)
        scores = module.score_out(hidden)  # (B, T, G)
        if mask is not None:
            scores = scores.masked_fill(~mask.unsqueeze(-1), _PEER_FILL)
        weights = F.softmax(scores, 1)
        pooled = [torch.sum(weights[:, :, g : g + 1] * tokens, 1) for g in range(module.glimpses)]
        return module.output(torch.cat(pooled, 1))


def plain_formulation(module: nn.Module, **options: Any) -> nn.Module:
    """The peer formulation of a token module, sharing its weights."""
    if isinstance(module, BilinearAttention):
        return PeerBilinearAttention(module, **options)
    if isinstance(module, BAN):
        return PeerBAN(module)
    if isinstance(module, SelfAttentionPool):
        return PeerSelfAttentionPool(module)
    return explicit_attention(module)
