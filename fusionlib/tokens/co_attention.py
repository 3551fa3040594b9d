r"""Co-attention: self-attention on one token set, guided attention from the other (MCAN: Yu et al.,
"Deep Modular Co-Attention Networks for Visual Question Answering", CVPR 2019).

Post-LN blocks, with $\mathrm{MHA}$ masked by the keys' padding:

$$\mathrm{SA}(X):\quad X \leftarrow \mathrm{LN}(X + \mathrm{Drop}(\mathrm{MHA}(X, X))),\quad
X \leftarrow \mathrm{LN}(X + \mathrm{Drop}(\mathrm{FFN}(X)))$$

$$\mathrm{SGA}(Y \mid X):\quad Y \leftarrow \mathrm{LN}(Y + \mathrm{Drop}(\mathrm{MHA}(Y, Y))),\quad
Y \leftarrow \mathrm{LN}(Y + \mathrm{Drop}(\mathrm{MHA}(Y, X))),\quad
Y \leftarrow \mathrm{LN}(Y + \mathrm{Drop}(\mathrm{FFN}(Y)))$$

Encoder-decoder: $X_L = \mathrm{SA}^L(X)$, then $Y_L = \mathrm{SGA}^L(Y \mid X_L)$; stacked: layer $l$
runs $X_l = \mathrm{SA}_l(X_{l-1})$ and $Y_l = \mathrm{SGA}_l(Y_{l-1} \mid X_l)$ (the same parameters).

Axis legend: ``*`` leading dims, ``N`` tokens of x, ``M`` tokens of y, ``d`` = ``dim``.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .._validation import check_choice, check_positive_int, check_probability
from ._attention import MultiHeadAttention, allowed_pairs
from ._checks import check_token_pair
from ._feedforward import FeedForward
from ._masks import zero_padding
from ._module import TokenModule
from ._norms import LAYERNORMS, layer_norm

__all__ = ["CoAttention", "GuidedAttentionBlock", "SelfAttentionBlock"]

MODES = ("encoder_decoder", "stacked")
Device = torch.device | str | None


class _Residual(nn.Module):
    """``LN(z + Drop(branch))``: MCAN's post-LN residual connection."""

    def __init__(
        self, dim: int, dropout: float, norm: str, device: Device, dtype: torch.dtype | None
    ) -> None:
        super().__init__()
        self.dropout = dropout
        self.norm = layer_norm(norm, dim, device, dtype)

    def forward(self, z: Tensor, branch: Tensor) -> Tensor:
        dropped = F.dropout(branch, self.dropout, self.training) if self.dropout else branch
        return self.norm(z + dropped)


class SelfAttentionBlock(nn.Module):
    """MCAN's SA: self-attention then the feed-forward block, each post-LN. ``12d² + 13d`` parameters."""

    def __init__(self, dim: int, heads: int, ff_mult: int, dropout: float, norm: str, device: Device,
                 dtype: torch.dtype | None) -> None:  # fmt: skip
        super().__init__()
        self.attention = MultiHeadAttention(dim, heads, dropout=dropout, device=device, dtype=dtype)
        self.after_attention = _Residual(dim, dropout, norm, device, dtype)
        self.feedforward = FeedForward(dim, ff_mult, dropout, device=device, dtype=dtype)
        self.after_feedforward = _Residual(dim, dropout, norm, device, dtype)

    def forward(self, x: Tensor, allowed: Tensor | None, need_weights: bool) -> tuple[Tensor, Tensor | None]:
        attended, weights = self.attention(x, x, allowed, need_weights)
        x = self.after_attention(x, attended)
        return self.after_feedforward(x, self.feedforward(x)), weights


class GuidedAttentionBlock(nn.Module):
    """MCAN's SGA: self-attention, attention guided by the other set, the feed-forward block; each
    post-LN. ``16d² + 19d`` parameters (MMF's builds one more, unused, LayerNorm)."""

    def __init__(self, dim: int, heads: int, ff_mult: int, dropout: float, norm: str, device: Device,
                 dtype: torch.dtype | None) -> None:  # fmt: skip
        super().__init__()
        self.self_attention = MultiHeadAttention(dim, heads, dropout=dropout, device=device, dtype=dtype)
        self.after_self_attention = _Residual(dim, dropout, norm, device, dtype)
        self.guided_attention = MultiHeadAttention(dim, heads, dropout=dropout, device=device, dtype=dtype)
        self.after_guided_attention = _Residual(dim, dropout, norm, device, dtype)
        self.feedforward = FeedForward(dim, ff_mult, dropout, device=device, dtype=dtype)
        self.after_feedforward = _Residual(dim, dropout, norm, device, dtype)

    def forward(self, y: Tensor, x: Tensor, y_allowed: Tensor | None, x_allowed: Tensor | None,
                need_weights: bool) -> tuple[Tensor, Tensor | None, Tensor | None]:  # fmt: skip
        attended, self_weights = self.self_attention(y, y, y_allowed, need_weights)
        y = self.after_self_attention(y, attended)
        guided, guided_weights = self.guided_attention(y, x, x_allowed, need_weights)
        y = self.after_guided_attention(y, guided)
        return self.after_feedforward(y, self.feedforward(y)), self_weights, guided_weights


class CoAttention(TokenModule):
    r"""MCAN's co-attention layers: ``x`` attends over itself (SA), ``y`` over itself and over ``x`` (SGA).

    In MCAN, ``x`` is the question's words and ``y`` the image's regions. Both sets are masked by the
    masks given (MCAN infers them from all-zero features); padded tokens come out as zeros, and a set
    with no real token gives exactly zero from every attention over it.

    Args:
        x_dim: width of ``x``'s tokens (the guide).
        y_dim: width of ``y``'s tokens (the guided set).
        dim: the layers' width; a set is projected to it (``nn.Linear``) only where its width differs.
        heads: attention heads.
        layers: number of SA and of SGA blocks.
        mode: ``"encoder_decoder"`` (every SGA guided by the last SA) or ``"stacked"`` (each SGA by the
            SA of its depth).
        ff_mult: the feed-forward block's expansion (MCAN: 4, i.e. 2048 at 512).
        dropout: on the attention maps, inside the feed-forward blocks and on each residual branch.
        layernorm: ``"torch"`` (``nn.LayerNorm``, as MMF) or ``"mcan"`` (the unbiased standard deviation plus 1e-6, as
            mcan-vqa and openvqa); checkpoints of either are reproduced only with their own.
        token_dropout: in training, each real token of either set is hidden, with this probability, from
            every attention over its set (one draw per set and sample for all the layers; a row keeps at
            least one); every token's own output is still computed.

    Shape:
        ``x (*, N, x_dim)``, ``y (*, M, y_dim)``, masks ``(*, N)``, ``(*, M)`` (or lengths ``(*,)``),
        leading dims broadcast -> ``(x' (*, N, dim), y' (*, M, dim))``; with ``return_attention`` also a
        dict of per-layer weights: ``"x_self"`` ``(*, heads, N, N)``, ``"y_self"`` ``(*, heads, M, M)``,
        ``"y_guided"`` ``(*, heads, M, N)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> mcan = fl.CoAttention(512, 2048, dim=512, heads=8, layers=6)
        >>> words, regions = torch.randn(2, 14, 512), torch.randn(2, 100, 2048)
        >>> x, y = mcan(words, regions, x_lengths=torch.tensor([14, 6]), y_lengths=torch.tensor([100, 36]))
        >>> x.shape, y.shape, y[1, 36:].abs().max().item()
        (torch.Size([2, 14, 512]), torch.Size([2, 100, 512]), 0.0)
    """

    def __init__(
        self,
        x_dim: int,
        y_dim: int,
        dim: int = 512,
        heads: int = 8,
        layers: int = 6,
        mode: Literal["encoder_decoder", "stacked"] = "encoder_decoder",
        *,
        ff_mult: int = 4,
        dropout: float = 0.1,
        layernorm: Literal["torch", "mcan"] = "torch",
        token_dropout: float = 0.0,
        device: Device = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.x_dim = check_positive_int(owner, "x_dim", x_dim)
        self.y_dim = check_positive_int(owner, "y_dim", y_dim)
        self.dim = check_positive_int(owner, "dim", dim)
        heads = check_positive_int(owner, "heads", heads)
        if self.dim % heads:
            raise ValueError(f"{owner}: dim={self.dim} must be a multiple of heads={heads}")
        layers = check_positive_int(owner, "layers", layers, minimum=0)
        self.mode = check_choice(owner, "mode", mode, MODES)
        ff_mult = check_positive_int(owner, "ff_mult", ff_mult)
        dropout = check_probability(owner, "dropout", dropout)
        norm = check_choice(owner, "layernorm", layernorm, LAYERNORMS)
        self.token_dropout = check_probability(owner, "token_dropout", token_dropout)
        self.x_projection = (
            None if self.x_dim == self.dim else nn.Linear(self.x_dim, self.dim, device=device, dtype=dtype)
        )
        self.y_projection = (
            None if self.y_dim == self.dim else nn.Linear(self.y_dim, self.dim, device=device, dtype=dtype)
        )
        self.encoder = nn.ModuleList(
            SelfAttentionBlock(self.dim, heads, ff_mult, dropout, norm, device, dtype) for _ in range(layers)
        )
        self.decoder = nn.ModuleList(
            GuidedAttentionBlock(self.dim, heads, ff_mult, dropout, norm, device, dtype)
            for _ in range(layers)
        )
        self._record(x_dim=self.x_dim, y_dim=self.y_dim, dim=self.dim, heads=heads, layers=layers, mode=self.mode,
                     ff_mult=ff_mult, dropout=dropout, layernorm=norm, token_dropout=self.token_dropout)  # fmt: skip

    def forward(
        self,
        x: Tensor,
        y: Tensor,
        x_mask: Tensor | None = None,
        y_mask: Tensor | None = None,
        *,
        x_lengths: Tensor | None = None,
        y_lengths: Tensor | None = None,
        return_attention: bool = False,
    ) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, dict[str, list[Tensor]]]:
        """``(x', y')``, zero at padded tokens; with ``return_attention`` also the maps, by block kind."""
        x_mask, y_mask = check_token_pair(
            type(self).__name__, (self.x_dim, self.y_dim), x, y, x_mask, y_mask, x_lengths, y_lengths
        )
        x, y = zero_padding(x, x_mask), zero_padding(y, y_mask)
        if self.x_projection is not None:
            x = self.x_projection(x)
        if self.y_projection is not None:
            y = self.y_projection(y)
        leading = torch.broadcast_shapes(x.shape[:-2], y.shape[:-2])
        x_keys = self.kept_tokens(x_mask, leading, x.shape[-2], x.device)
        y_keys = self.kept_tokens(y_mask, leading, y.shape[-2], y.device)
        x_allowed = allowed_pairs(None, x_keys, x.shape[-2], x.shape[-2])
        y_allowed = allowed_pairs(None, y_keys, y.shape[-2], y.shape[-2])
        guide_allowed = allowed_pairs(None, x_keys, y.shape[-2], x.shape[-2])
        maps: dict[str, list[Tensor]] = {"x_self": [], "y_self": [], "y_guided": []}
        encoders: list[SelfAttentionBlock] = list(self.encoder)  # type: ignore[arg-type]
        decoders: list[GuidedAttentionBlock] = list(self.decoder)  # type: ignore[arg-type]
        if self.mode == "encoder_decoder":
            for block in encoders:
                x, weights = block(x, x_allowed, return_attention)
                _keep(maps["x_self"], weights)
            for guided in decoders:
                y, self_weights, guided_weights = guided(y, x, y_allowed, guide_allowed, return_attention)
                _keep(maps["y_self"], self_weights)
                _keep(maps["y_guided"], guided_weights)
        else:
            for block, guided in zip(encoders, decoders):
                x, weights = block(x, x_allowed, return_attention)
                y, self_weights, guided_weights = guided(y, x, y_allowed, guide_allowed, return_attention)
                _keep(maps["x_self"], weights)
                _keep(maps["y_self"], self_weights)
                _keep(maps["y_guided"], guided_weights)
        x, y = zero_padding(x, x_mask), zero_padding(y, y_mask)
        return (x, y, maps) if return_attention else (x, y)


def _keep(maps: list[Tensor], weights: Tensor | None) -> None:
    if weights is not None:
        maps.append(weights)
