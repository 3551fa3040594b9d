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

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from .._base import Fusion
from .._registry import get_fusion_class
from .._validation import check_mask_broadcasts, check_positive_int, check_probability, describe_mask
from ._masks import masked_softmax, token_mask, zero_padding
from ._module import TokenModule, build_scorer

__all__ = ["AttentionPool"]


class AttentionPool(TokenModule):
    r"""Pool a set of tokens with ``glimpses`` attention maps, each token scored by a fusion with the query.

    $$s = f(q, t_k) \in \mathbb{R}^G,\quad a_{g,\cdot} = \mathrm{softmax}_{k : m_k}(s_{\cdot,g}),\quad
    p = [a_1^\top T; \dots; a_G^\top T]$$

    Args:
        query_dim: size of the query's last dim.
        token_dim: size of each token's last dim.
        glimpses: number of attention maps; the output concatenates one pooled token per glimpse.
        fusion: the scorer: a registry name (``fusionlib.list_fusions()``), built as
            ``create(fusion, (query_dim, token_dim), glimpses, **options)``; a fusion's ``config()``; or
            a built fusion of those sizes.
        token_dropout: in training, each real token is left out of the pooling with this probability
            (a row keeps at least one of its real tokens).
        **options: the scorer's hyperparameters (``mm_dim``, ``chunks``, ...), where it is given by name;
            ``missing_inputs=True`` lets the query be absent.

    Shape:
        ``query (*, query_dim)``, ``tokens (*, T, token_dim)``, ``mask (*, T)`` (True: a real token; bool
        or 0/1) or ``lengths (*,)``, the leading dims broadcast -> ``(*, glimpses * token_dim)``
        (``output_dim``). With a scorer built with ``missing_inputs=True``, ``query=None`` (absent from
        every sample) or ``present (*,)`` bool (False where a sample has no query): the scorer then
        treats the query as it treats any absent input (`missing-inputs`).

    Attributes:
        scorer: the fusion, ``(*, query_dim), (*, token_dim) -> (*, glimpses)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> pool = fl.AttentionPool(512, 2048, glimpses=2, fusion="mlb", mm_dim=64)
        >>> question, regions = torch.randn(3, 512), torch.randn(3, 36, 2048)
        >>> valid = torch.arange(36) < torch.tensor([[36], [10], [0]])  # 36, 10 and 0 real regions
        >>> pool(question, regions, mask=valid).shape, pool.output_dim
        (torch.Size([3, 4096]), 4096)
        >>> weights = pool.attention(question, regions, mask=valid)
        >>> weights.shape, weights[1, :, 10:].abs().max().item(), weights[2].abs().max().item()
        (torch.Size([3, 2, 36]), 0.0, 0.0)
    """

    def __init__(
        self,
        query_dim: int,
        token_dim: int,
        glimpses: int = 1,
        fusion: str | Mapping[str, Any] | Fusion = "block",
        *,
        token_dropout: float = 0.0,
        **options: Any,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.query_dim = check_positive_int(owner, "query_dim", query_dim)
        self.token_dim = check_positive_int(owner, "token_dim", token_dim)
        self.glimpses = check_positive_int(owner, "glimpses", glimpses)
        self.token_dropout = check_probability(owner, "token_dropout", token_dropout)
        if isinstance(fusion, str):
            required = get_fusion_class(fusion).required_output_dim((self.query_dim, self.token_dim))
            if required is not None and required != self.glimpses:
                raise ValueError(
                    f"{owner}: fusion={fusion!r} cannot score tokens: its output has {required} features "
                    f"(fixed by its inputs), and a scorer needs glimpses={self.glimpses}; choose another fusion"
                )
        self.scorer = build_scorer(owner, fusion, (self.query_dim, self.token_dim), self.glimpses, options)
        self.fusion = type(self.scorer).registry_name
        self._record(query_dim=self.query_dim, token_dim=self.token_dim, glimpses=self.glimpses, fusion=fusion,
                     token_dropout=self.token_dropout, **options)  # fmt: skip

    @property
    def output_dim(self) -> int:
        """Width of the output: one pooled token per glimpse."""
        return self.glimpses * self.token_dim

    def forward(
        self,
        query: Tensor | None,
        tokens: Tensor,
        mask: Tensor | None = None,
        *,
        lengths: Tensor | None = None,
        present: Tensor | None = None,
    ) -> Tensor:
        """``(*, query_dim)``, ``(*, T, token_dim)``, ``(*, T)`` mask or ``(*,)`` lengths ->
        ``(*, glimpses * token_dim)``."""
        weights, tokens = self._weights(query, tokens, mask, lengths, present, maps=False)
        pooled = torch.matmul(weights, tokens)  # (*, G, T) @ (*, T, D) -> (*, G, D)
        return pooled.flatten(-2)  # "... g d -> ... (g d)"

    def attention(
        self,
        query: Tensor | None,
        tokens: Tensor,
        mask: Tensor | None = None,
        *,
        lengths: Tensor | None = None,
        present: Tensor | None = None,
    ) -> Tensor:
        """The attention weights, ``(*, glimpses, T)``: each glimpse sums to 1 over the valid tokens
        (to 0 where a row has none), 0 on padding."""
        return self._weights(query, tokens, mask, lengths, present, maps=True)[0]

    def _weights(
        self,
        query: Tensor | None,
        tokens: Tensor,
        mask: Tensor | None,
        lengths: Tensor | None,
        present: Tensor | None,
        maps: bool,
    ) -> tuple[Tensor, Tensor]:
        """The weights ``(*, G, T)`` and the tokens with padding zeroed, broadcast to the same leading dims.
        Only ``maps`` zeroes the weights of an empty row: pooled, they meet zeroed tokens and give 0."""
        mask = self._check(query, tokens, mask, lengths, present)
        tokens = zero_padding(tokens, mask)  # torch.where broadcasts both ways, unlike masked_fill
        if query is None:
            scores = self.scorer(None, tokens)  # (*, T, G): the query absent from every sample
        else:
            pairs = None
            if present is not None:  # (*,) -> (*, 1, 2): the query's flag for every token, the tokens present
                pairs = torch.stack([present, torch.ones_like(present)], -1).unsqueeze(-2)
            scores = self.scorer(query.unsqueeze(-2), tokens, present=pairs)  # (*, T, G)
        mask = self.kept_tokens(mask, scores.shape[:-2], tokens.shape[-2], tokens.device)
        column = None if mask is None else mask.unsqueeze(-1)  # (*, T, 1)
        weights = masked_softmax(scores, column, -2, zero_empty=maps).transpose(-1, -2)  # (*, G, T)
        leading = weights.shape[:-2]
        return weights, tokens.expand(*leading, *tokens.shape[-2:])

    def _check(
        self,
        query: Tensor | None,
        tokens: Tensor,
        mask: Tensor | None,
        lengths: Tensor | None,
        present: Tensor | None,
    ) -> Tensor | None:
        owner = type(self).__name__
        if (query is None or present is not None) and not self.scorer.missing_inputs:
            raise ValueError(
                f"{owner}: an absent query (query=None or present=) needs a scorer built with "
                f"missing_inputs=True, e.g. AttentionPool(..., missing_inputs=True)"
            )
        if present is not None and (not isinstance(present, Tensor) or present.dtype != torch.bool):
            raise TypeError(
                f"{owner}: present must be a bool tensor of shape (*,), got {describe_mask('present', present)}"
            )
        if query is None:
            query = tokens.new_zeros(self.query_dim)  # shape checks only: nothing reads it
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


def _shape(value: Any) -> str:
    return f"shape {tuple(value.shape)}" if isinstance(value, Tensor) else repr(value)
