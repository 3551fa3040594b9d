r"""Attention pooling: a fusion of a query with each token scores it, a masked softmax weighs the tokens.

$$s_{k,g} = f(q, t_k)_g,\qquad
a_{g,k} = \frac{m_k\, e^{s_{k,g}}}{\sum_{l} m_l\, e^{s_{l,g}}},\qquad
p = [\textstyle\sum_k a_{1,k} t_k;\ \dots;\ \sum_k a_{G,k} t_k]$$

with $f$ any registered fusion built with ``output_dim = glimpses`` ($G$), $m_k \in \{0, 1\}$ the padding
mask. This is the attention of VQA models (block.bootstrap.pytorch's ``vqa_net.Attention``, there without a
mask, after flattening the tokens to 2-D), with what padded batches need:

- a padded token gets exactly zero weight, and its values, NaN included, change nothing (they are
  replaced by zeros before the fusion sees them, so no gradient flows through them either);
- a row without any valid token pools to zeros, with finite gradients (no NaN from a softmax over nothing);
- the leading dims of query, tokens and mask broadcast, as in every fusion.

Axis legend: ``*`` leading dims, ``T`` tokens, ``D`` token features, ``G`` glimpses.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from .._registry import create, get_fusion_class
from .._validation import check_mask_broadcasts, check_positive_int
from ._masks import masked_softmax, token_mask, zero_padding

__all__ = ["AttentionPool"]


class AttentionPool(nn.Module):
    r"""Pool a set of tokens with ``glimpses`` attention maps, each token scored by a fusion with the query.

    $$s = f(q, t_k) \in \mathbb{R}^G,\quad a_{g,\cdot} = \mathrm{softmax}_{k : m_k}(s_{\cdot,g}),\quad
    p = [a_1^\top T; \dots; a_G^\top T]$$

    Args:
        query_dim: size of the query's last dim.
        token_dim: size of each token's last dim.
        glimpses: number of attention maps; the output concatenates one pooled token per glimpse.
        fusion: registry name of the scorer (``fusionlib.list_fusions()``), built as
            ``create(fusion, (query_dim, token_dim), glimpses, **options)``.
        **options: the scorer's hyperparameters (``mm_dim``, ``chunks``, ...).

    Shape:
        ``query (*, query_dim)``, ``tokens (*, T, token_dim)``, ``mask (*, T)`` bool (True: a real token),
        the leading dims broadcast -> ``(*, glimpses * token_dim)``.

    Attributes:
        scorer: the fusion, ``(*, query_dim), (*, token_dim) -> (*, glimpses)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> pool = fl.AttentionPool(512, 2048, glimpses=2, fusion="mlb", mm_dim=64)
        >>> question, regions = torch.randn(3, 512), torch.randn(3, 36, 2048)
        >>> valid = torch.arange(36) < torch.tensor([[36], [10], [0]])  # 36, 10 and 0 real regions
        >>> pool(question, regions, mask=valid).shape
        torch.Size([3, 4096])
        >>> weights = pool.attention(question, regions, mask=valid)
        >>> weights.shape, weights[1, :, 10:].abs().max().item(), weights[2].abs().max().item()
        (torch.Size([3, 2, 36]), 0.0, 0.0)
    """

    def __init__(
        self, query_dim: int, token_dim: int, glimpses: int = 1, fusion: str = "block", **options: Any
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.query_dim = check_positive_int(owner, "query_dim", query_dim)
        self.token_dim = check_positive_int(owner, "token_dim", token_dim)
        self.glimpses = check_positive_int(owner, "glimpses", glimpses)
        if not isinstance(fusion, str):
            raise TypeError(f"{owner}: fusion must be a registry name (str), got {fusion!r}")
        required = get_fusion_class(fusion).required_output_dim((self.query_dim, self.token_dim))
        if required is not None and required != self.glimpses:
            raise ValueError(
                f"{owner}: fusion={fusion!r} cannot score tokens: its output has {required} features "
                f"(fixed by its inputs), and a scorer needs glimpses={self.glimpses}; choose another fusion"
            )
        self.fusion = fusion
        self.scorer = create(fusion, (self.query_dim, self.token_dim), self.glimpses, **options)

    def forward(
        self, query: Tensor, tokens: Tensor, mask: Tensor | None = None, *, lengths: Tensor | None = None
    ) -> Tensor:
        """``(*, query_dim)``, ``(*, T, token_dim)``, ``(*, T)`` mask or ``(*,)`` lengths ->
        ``(*, glimpses * token_dim)``."""
        weights, tokens = self._weights(query, tokens, mask, lengths)
        pooled = torch.matmul(weights, tokens)  # (*, G, T) @ (*, T, D) -> (*, G, D)
        return pooled.flatten(-2)  # "... g d -> ... (g d)"

    def attention(
        self, query: Tensor, tokens: Tensor, mask: Tensor | None = None, *, lengths: Tensor | None = None
    ) -> Tensor:
        """The attention weights, ``(*, glimpses, T)``: each glimpse sums to 1 over the valid tokens
        (to 0 where a row has none), 0 on padding."""
        return self._weights(query, tokens, mask, lengths)[0]

    def _weights(
        self, query: Tensor, tokens: Tensor, mask: Tensor | None, lengths: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        """The weights ``(*, G, T)`` and the tokens with padding zeroed, broadcast to the same leading dims."""
        mask = self._check(query, tokens, mask, lengths)
        tokens = zero_padding(tokens, mask)  # torch.where broadcasts both ways, unlike masked_fill
        scores = self.scorer(query.unsqueeze(-2), tokens)  # (*, T, G)
        column = None if mask is None else mask.unsqueeze(-1)  # (*, T, 1)
        weights = masked_softmax(scores, column, dim=-2).transpose(-1, -2)  # (*, G, T)
        leading = weights.shape[:-2]
        return weights, tokens.expand(*leading, *tokens.shape[-2:])

    def _check(
        self, query: Tensor, tokens: Tensor, mask: Tensor | None, lengths: Tensor | None
    ) -> Tensor | None:
        owner = type(self).__name__
        if not isinstance(query, Tensor) or query.dim() == 0 or query.shape[-1] != self.query_dim:
            raise ValueError(
                f"{owner}: query must have shape (*, query_dim={self.query_dim}), got {_shape(query)}"
            )
        if not isinstance(tokens, Tensor) or tokens.dim() < 2 or tokens.shape[-1] != self.token_dim:
            raise ValueError(
                f"{owner}: tokens must have shape (*, T, token_dim={self.token_dim}), got {_shape(tokens)}"
            )
        mask = token_mask(owner, "mask", mask, lengths, tokens.shape[-2])
        if mask is None:
            return None
        try:
            leading = torch.broadcast_shapes(query.shape[:-1], tokens.shape[:-2])
        except RuntimeError:
            raise ValueError(
                f"{owner}: the leading dims of query {tuple(query.shape[:-1])} and tokens "
                f"{tuple(tokens.shape[:-2])} do not broadcast"
            ) from None
        check_mask_broadcasts(owner, "mask", mask, leading, "the query and tokens")
        return mask

    def extra_repr(self) -> str:
        return f"query_dim={self.query_dim}, token_dim={self.token_dim}, glimpses={self.glimpses}"


def _shape(value: Any) -> str:
    return f"shape {tuple(value.shape)}" if isinstance(value, Tensor) else repr(value)
