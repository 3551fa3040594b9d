r"""Cross-modal attention: a query stream attends over a context stream of any length (MulT's crossmodal
encoder: Tsai et al., ACL 2019).

$$Z_0 = \mathrm{Drop}\big(s\, Z W_z + P\big),\quad C_0 = \mathrm{Drop}\big(s\, C W_c + P\big)$$

$$Z \leftarrow Z + \mathrm{Drop}\big(\mathrm{MHA}(\mathrm{LN}_1(Z), \mathrm{LN}_c(C_0))\big),\qquad
Z \leftarrow Z + \mathrm{Drop}\big(\mathrm{FFN}(\mathrm{LN}_2(Z))\big)$$

for each of the ``layers`` pre-LN layers, then a final $\mathrm{LN}$. $W_z, W_c$ are bias-free projections
to ``dim`` (absent where a stream is already ``dim`` wide), $s = \sqrt{d}$ with ``scale_embeddings``, $P$
sinusoidal positions with ``positions``, $\mathrm{LN}_c = \mathrm{LN}_1$ with ``shared_norm`` (as MulT).

Axis legend: ``*`` leading dims, ``T_q`` query positions, ``T_k`` context positions, ``d`` = ``dim``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .._validation import check_bool, check_positive_int, check_probability
from ._attention import MultiHeadAttention, allowed_pairs
from ._checks import check_token_pair
from ._feedforward import FeedForward
from ._masks import zero_padding
from ._module import TokenModule
from ._positions import sinusoidal_positions

__all__ = ["CrossAttention"]


class _CrossLayer(nn.Module):
    """One pre-LN layer: attention over the context, then the feed-forward block, each residual."""

    def __init__(self, dim: int, heads: int, ff_mult: int, dropout: float, attention_dropout: float,
                 shared_norm: bool, device: torch.device | str | None, dtype: torch.dtype | None) -> None:  # fmt: skip
        super().__init__()
        self.dropout = dropout
        self.norm_query = nn.LayerNorm(dim, device=device, dtype=dtype)
        self.norm_context = None if shared_norm else nn.LayerNorm(dim, device=device, dtype=dtype)
        self.attention = MultiHeadAttention(dim, heads, dropout=attention_dropout, device=device, dtype=dtype)
        self.norm_feedforward = nn.LayerNorm(dim, device=device, dtype=dtype)
        self.feedforward = FeedForward(dim, ff_mult, dropout, device=device, dtype=dtype)

    def forward(self, z: Tensor, context: Tensor, allowed: Tensor | None, need_weights: bool
                ) -> tuple[Tensor, Tensor | None]:  # fmt: skip
        norm_context = self.norm_query if self.norm_context is None else self.norm_context
        attended, weights = self.attention(self.norm_query(z), norm_context(context), allowed, need_weights)
        z = z + self._drop(attended)
        z = z + self._drop(self.feedforward(self.norm_feedforward(z)))
        return z, weights

    def _drop(self, x: Tensor) -> Tensor:
        return F.dropout(x, self.dropout, self.training) if self.dropout else x


class CrossAttention(TokenModule):
    r"""A stack of pre-LN cross-attention layers: each query token attends over the context's real tokens.

    $$Z \leftarrow Z + \mathrm{MHA}(\mathrm{LN}(Z), \mathrm{LN}(C), \mathrm{LN}(C)),\qquad
    Z \leftarrow Z + \mathrm{FFN}(\mathrm{LN}(Z)),\qquad \text{then a final LN}$$

    The options reproduce MulT's crossmodal encoder (``shared_norm=True, scale_embeddings=True,
    positions=True, causal=True``, its dropouts) but default to none of them. Unlike MulT, both streams
    are masked: padded context tokens are never attended, and padded query tokens come out as zeros.
    When the context has no real token, the attention adds exactly 0 and only the feed-forward blocks
    change the queries.

    Args:
        query_dim: width of the query tokens ``x``.
        context_dim: width of the context tokens.
        dim: the layers' width (default ``query_dim``); each stream is projected to it, without bias,
            only where its width differs.
        heads: attention heads (``dim`` must be a multiple).
        layers: number of layers (0: the projections, embeddings and final norm only).
        ff_mult: the feed-forward block's expansion.
        dropout: on each residual branch and inside the feed-forward block (MulT's ``res_dropout`` and
            ``relu_dropout``).
        attention_dropout: on the attention weights.
        embed_dropout: on both streams after the embedding.
        shared_norm: one LayerNorm for the queries and the context in each layer, as MulT.
        scale_embeddings: multiply both streams by $\sqrt{d}$ before the positions, as MulT.
        positions: add sinusoidal positions (`fusionlib.tokens._positions`) to both streams, as MulT.
        causal: MulT's cross-length mask: query ``i`` attends key ``j`` only when ``j <= i + |T_k - T_q|``.
        final_norm: a LayerNorm on the output.
        token_dropout: in training, each real context token (each real token of ``x``, as a key, with
            ``context=None``) is hidden from every layer's attention with this probability (a row keeps
            at least one); the queries' own outputs are all computed.

    Shape:
        ``x (*, T_q, query_dim)``, ``context (*, T_k, context_dim)``, masks ``(*, T_q)`` and ``(*, T_k)``
        (or lengths ``(*,)``), leading dims broadcast -> ``(*, T_q, dim)``; with ``return_attention``
        also a list, one per layer, of ``(*, heads, T_q, T_k)`` weights.

    Examples:
        >>> import torch, fusionlib as fl
        >>> mult_encoder = fl.CrossAttention(30, 30, heads=5, layers=5, shared_norm=True)
        >>> fl.count_parameters(mult_encoder)
        56010
        >>> text, audio = torch.randn(2, 50, 30), torch.randn(2, 375, 30)
        >>> mult_encoder(text, audio, context_lengths=torch.tensor([375, 200])).shape
        torch.Size([2, 50, 30])
    """

    def __init__(
        self,
        query_dim: int,
        context_dim: int,
        dim: int | None = None,
        heads: int = 8,
        layers: int = 1,
        ff_mult: int = 4,
        dropout: float = 0.1,
        *,
        attention_dropout: float = 0.0,
        embed_dropout: float = 0.0,
        shared_norm: bool = False,
        scale_embeddings: bool = False,
        positions: bool = False,
        causal: bool = False,
        final_norm: bool = True,
        token_dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.query_dim = check_positive_int(owner, "query_dim", query_dim)
        self.context_dim = check_positive_int(owner, "context_dim", context_dim)
        self.dim = self.query_dim if dim is None else check_positive_int(owner, "dim", dim)
        self.heads = check_positive_int(owner, "heads", heads)
        if self.dim % self.heads:
            raise ValueError(f"{owner}: dim={self.dim} must be a multiple of heads={self.heads}")
        self.layer_count = check_positive_int(owner, "layers", layers, minimum=0)
        ff_mult = check_positive_int(owner, "ff_mult", ff_mult)
        dropout = check_probability(owner, "dropout", dropout)
        attention_dropout = check_probability(owner, "attention_dropout", attention_dropout)
        self.embed_dropout = check_probability(owner, "embed_dropout", embed_dropout)
        shared_norm = check_bool(owner, "shared_norm", shared_norm)
        self.scale_embeddings = check_bool(owner, "scale_embeddings", scale_embeddings)
        self.positions = check_bool(owner, "positions", positions)
        self.causal = check_bool(owner, "causal", causal)
        final_norm = check_bool(owner, "final_norm", final_norm)
        self.token_dropout = check_probability(owner, "token_dropout", token_dropout)
        self.query_projection = self._projection(self.query_dim, device, dtype)
        self.context_projection = self._projection(self.context_dim, device, dtype)
        self.layers = nn.ModuleList(
            _CrossLayer(self.dim, self.heads, ff_mult, dropout, attention_dropout, shared_norm, device, dtype)
            for _ in range(self.layer_count)
        )
        self.final_norm = nn.LayerNorm(self.dim, device=device, dtype=dtype) if final_norm else None
        self._record(query_dim=self.query_dim, context_dim=self.context_dim, dim=self.dim, heads=self.heads,
                     layers=self.layer_count, ff_mult=ff_mult, dropout=dropout, attention_dropout=attention_dropout,
                     embed_dropout=self.embed_dropout, shared_norm=shared_norm,
                     scale_embeddings=self.scale_embeddings, positions=self.positions, causal=self.causal,
                     final_norm=final_norm, token_dropout=self.token_dropout)  # fmt: skip

    def forward(
        self,
        x: Tensor,
        context: Tensor | None,
        x_mask: Tensor | None = None,
        context_mask: Tensor | None = None,
        *,
        x_lengths: Tensor | None = None,
        context_lengths: Tensor | None = None,
        return_attention: bool = False,
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """The queries after the layers, ``(*, T_q, dim)``, zero at padded queries; with
        ``return_attention`` also each layer's weights ``(*, heads, T_q, T_k)``.

        ``context=None`` makes it a self-attention encoder: each layer attends over its own input (the
        keys are ``x``'s real tokens), as MulT's encoders after the crossmodal ones.
        """
        owner = type(self).__name__
        if context is None:
            if context_mask is not None or context_lengths is not None:
                raise ValueError(f"{owner}: context_mask and context_lengths need a context")
            if self.query_dim != self.context_dim:
                raise ValueError(
                    f"{owner}: self-attention (context=None) needs query_dim == context_dim, got "
                    f"{self.query_dim} and {self.context_dim}"
                )
            x_mask, _ = check_token_pair(owner, (self.query_dim, self.query_dim), x, x, x_mask, None, x_lengths,
                                         None, names=("x", "x"))  # fmt: skip
            context_mask = x_mask
        else:
            x_mask, context_mask = check_token_pair(
                owner, (self.query_dim, self.context_dim), x, context, x_mask, context_mask, x_lengths,
                context_lengths, names=("x", "context"),
            )  # fmt: skip
        return self.encode(x, context, x_mask, context_mask, return_attention=return_attention)

    def encode(
        self,
        x: Tensor,
        context: Tensor | None,
        x_mask: Tensor | None,
        context_mask: Tensor | None,
        *,
        keys: Tensor | None = None,
        return_attention: bool = False,
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """`forward` on checked inputs and bool masks (``context_mask`` is ``x_mask`` when ``context`` is
        ``None``). ``keys`` (``(*, T_k)`` bool) are the context tokens the attention reads, where a caller
        drew the token dropout itself (`MulT`, once per stream); by default ``context_mask``, thinned by
        ``token_dropout`` in training."""
        z = self._embed(zero_padding(x, x_mask), self.query_projection, x_mask)
        memory = None
        if context is not None:
            memory = self._embed(zero_padding(context, context_mask), self.context_projection, context_mask)
        source = z if memory is None else memory
        allowed = allowed_pairs(x_mask, context_mask, z.shape[-2], source.shape[-2], self.causal)
        if keys is None:
            leading = torch.broadcast_shapes(z.shape[:-2], source.shape[:-2])
            keys = self.kept_tokens(context_mask, leading, source.shape[-2], source.device)
        if keys is not None and keys is not context_mask:  # dropout: fewer keys, same positions and ranks
            kept = keys[..., None, None, :]
            allowed = kept if allowed is None else allowed & kept
        maps = []
        for layer in self.layers:
            z, weights = layer(z, z if memory is None else memory, allowed, return_attention)
            if weights is not None:
                maps.append(weights)
        if self.final_norm is not None:
            z = self.final_norm(z)
        z = zero_padding(z, x_mask)
        return (z, maps) if return_attention else z

    def _projection(self, width: int, device: torch.device | str | None, dtype: torch.dtype | None
                    ) -> nn.Linear | None:  # fmt: skip
        """MulT's bias-free 1x1 convolution to ``dim``, as a linear layer; none where already ``dim`` wide."""
        return (
            None if width == self.dim else nn.Linear(width, self.dim, bias=False, device=device, dtype=dtype)
        )

    def _embed(self, tokens: Tensor, projection: nn.Linear | None, mask: Tensor | None) -> Tensor:
        """Projection, $\\sqrt{d}$ scaling, positions, dropout: as MulT embeds each stream."""
        if projection is not None:
            tokens = projection(tokens)
        if self.scale_embeddings:
            tokens = tokens * math.sqrt(self.dim)
        if self.positions:
            tokens = tokens + sinusoidal_positions(
                tokens.shape[-2], self.dim, mask, dtype=tokens.dtype, device=tokens.device
            )
        return F.dropout(tokens, self.embed_dropout, self.training) if self.embed_dropout else tokens
