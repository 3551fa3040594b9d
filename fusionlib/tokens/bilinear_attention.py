r"""Bilinear attention maps between two token sets (BAN: Kim, Jun and Zhang, NeurIPS 2018).

$$\tilde X = \sigma(X W_x^\top + b_x),\qquad \tilde Y = \sigma(Y W_y^\top + b_y),\qquad
L_{g,i,j} = \sum_c P_{g,c}\, \tilde X_{i,c}\, \tilde Y_{j,c} + p_g,\qquad
A_g = \operatorname{softmax}_{(i,j)\,:\,m^x_i m^y_j}(L_g)$$

$\tilde X, \tilde Y$ have $kK$ channels (``k · hidden``). The logits are exactly MLB (ReLU on the
projections, no normalisation, no output activation) with ``mm_dim = k·hidden`` and ``output_dim =
glimpses``, applied to every pair $(x_i, y_j)$; here they are one matrix product, never the
``(*, N, M, kK)`` tensor of the pairs.

Axis legend: ``*`` leading dims, ``N`` tokens of x, ``M`` tokens of y, ``G`` glimpses, ``C = k·hidden``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .._base import Fusion
from .._validation import check_activation, check_bool, check_choice, check_positive_int, check_probability
from ..layers import ACTIVATIONS
from ._checks import check_token_pair
from ._masks import masked_softmax, pair_mask, zero_padding
from ._module import TokenModule, build_scorer

__all__ = ["BilinearAttention", "bilinear_logits", "normalize_weight", "project"]

SOFTMAX_CHOICES = ("joint", "row", "none")


def bilinear_logits(x: Tensor, y: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    r"""$L_{g,i,j} = \sum_c W_{g,c}\, x_{i,c}\, y_{j,c} + b_g$ as one matrix product.

    The smaller token set is scaled by each glimpse's weights and its glimpses stacked along its tokens,
    so that one product against the other set does every glimpse: ``(*, N, C) @ (*, C, G·M)``. The only
    intermediate is ``(*, G·min(N, M), C)``; the pairs' ``(*, N, M, C)`` is never formed. (A product per
    glimpse, ``(*, G, N, C) @ (*, G, C, M)``, is as many GEMMs of ``M`` columns; BAN's ``einsum`` is
    5.6x slower at 100 x 14: ``benchmarks/token_kernels.py``.)

    Shape: ``x (*, N, C)``, ``y (*, M, C)`` (leading dims broadcast), ``weight (G, C)``, ``bias (G,)``
    -> ``(*, G, N, M)``.
    """
    glimpses = weight.shape[0]
    if y.shape[-2] <= x.shape[-2]:
        scaled = (y.unsqueeze(-3) * weight.unsqueeze(-2)).flatten(-3, -2)  # (*, G·M, C), glimpse-major
        logits = torch.matmul(x, scaled.transpose(-1, -2))  # (*, N, G·M)
        logits = logits.unflatten(-1, (glimpses, -1)).movedim(-2, -3)  # (*, G, N, M)
    else:
        scaled = (x.unsqueeze(-3) * weight.unsqueeze(-2)).flatten(-3, -2)  # (*, G·N, C)
        logits = torch.matmul(scaled, y.transpose(-1, -2)).unflatten(-2, (glimpses, -1))  # (*, G, N, M)
    return logits if bias is None else logits + bias[:, None, None]


def project(
    layer: nn.Module, tokens: Tensor, activation: str | None, dropout: float, training: bool
) -> Tensor:
    """BAN's projection of a token set: ``layer``, the activation (by name), dropout in training."""
    projected = layer(tokens)
    if activation is not None:
        projected = ACTIVATIONS[activation](projected)
    return F.dropout(projected, dropout, training) if dropout else projected


def normalize_weight(layer: nn.Linear) -> nn.Linear:
    r"""``layer`` with its weight reparametrised as $g\,V/\lVert V\rVert$, one scalar $g$ (BAN's
    ``weight_norm(..., dim=None)``, through the parametrizations API, which scripts and exports)."""
    # dim=None norms the whole weight (torch's documented behaviour; its annotation says int).
    return torch.nn.utils.parametrizations.weight_norm(layer, dim=None)  # type: ignore[arg-type]


class BilinearAttention(TokenModule):
    r"""BAN's bilinear attention: ``glimpses`` maps over the pairs of two token sets.

    $$L_{g,i,j} = \sum_c P_{g,c}\,\sigma(W_x x_i + b_x)_c\,\sigma(W_y y_j + b_y)_c + p_g,\qquad
    A_g = \operatorname{softmax}_{(i,j)\ \mathrm{valid}}(L_g)$$

    The softmax is joint over the valid pairs of a glimpse, as BAN's (``softmax="row"``: over ``j`` for
    each ``i``, each row of x attending over y). A pair is valid when both tokens are real; padded tokens
    get weight exactly 0 and their values change nothing; a glimpse with no valid pair is all zeros.

    ``scorer=`` replaces the low-rank bilinear logits by any registered fusion scoring each pair
    (``create(scorer, (x_dim, y_dim), glimpses, **scorer_options)``), applied by broadcasting: it forms
    the ``(*, N, M, ·)`` tensors of the pairs, so its memory grows as ``N·M`` times the fusion's width.

    Args:
        x_dim: token width of the first set ``x``.
        y_dim: token width of the second set ``y``.
        glimpses: number of attention maps ``G``.
        hidden: ``K``; the projections have ``k · hidden`` channels.
        k: rank multiplier of the projections (BAN's 3).
        softmax: ``"joint"`` over the pairs of a glimpse, ``"row"`` over ``y`` for each token of ``x``, or
            ``"none"``: the logits themselves, 0 on every invalid pair (DrugBAN's default, which pools with
            unnormalised logits).
        activation: on the projections (``None`` for none), ReLU as in BAN.
        dropout: on the projections, in training (openvqa uses 0.5 on x's).
        weight_norm: reparametrise each layer's weight as $g\,V/\lVert V\rVert$ with one scalar $g$
            (``torch.nn.utils.parametrizations.weight_norm``, ``dim=None``), as BAN's peers do; one
            parameter more per layer.
        scorer: a registry name, a fusion's config or a built fusion, instead of the bilinear logits.
        scorer_options: the scorer's hyperparameters, where it is given by name.
        token_dropout: in training, each real token of either set is left out of the maps with this
            probability, as if padded (a row keeps at least one of its real tokens).

    Shape:
        ``x (*, N, x_dim)``, ``y (*, M, y_dim)``, masks ``(*, N)`` and ``(*, M)`` (True: a real token;
        bool or 0/1 integers; or ``x_lengths``/``y_lengths`` ``(*,)``), leading dims broadcast ->
        ``(*, glimpses, N, M)``.

    Attributes:
        x_projection, y_projection: ``nn.Linear(x_dim, k·hidden)``, ``nn.Linear(y_dim, k·hidden)``.
        glimpse_logits: ``nn.Linear(k·hidden, glimpses)``: $P$ and $p$.
        scorer: the fusion, when ``scorer=`` is given (then the three layers above are not built).

    Examples:
        >>> import torch, fusionlib as fl
        >>> attention = fl.BilinearAttention(2048, 1024, glimpses=8, hidden=1024, k=3)
        >>> fl.count_parameters(attention)
        9467912
        >>> regions, words = torch.randn(2, 36, 2048), torch.randn(2, 14, 1024)
        >>> maps = attention(regions, words, y_lengths=torch.tensor([14, 9]))
        >>> maps.shape, maps[1, :, :, 9:].abs().max().item()
        (torch.Size([2, 8, 36, 14]), 0.0)
    """

    def __init__(
        self,
        x_dim: int,
        y_dim: int,
        glimpses: int = 8,
        hidden: int = 1024,
        k: int = 3,
        *,
        softmax: Literal["joint", "row", "none"] = "joint",
        activation: str | None = "relu",
        dropout: float = 0.0,
        scorer: str | Mapping[str, Any] | Fusion | None = None,
        scorer_options: Mapping[str, Any] | None = None,
        weight_norm: bool = False,
        token_dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.x_dim = check_positive_int(owner, "x_dim", x_dim)
        self.y_dim = check_positive_int(owner, "y_dim", y_dim)
        self.glimpses = check_positive_int(owner, "glimpses", glimpses)
        self.hidden = check_positive_int(owner, "hidden", hidden)
        self.k = check_positive_int(owner, "k", k)
        self.softmax = check_choice(owner, "softmax", softmax, SOFTMAX_CHOICES)
        self.activation = check_activation(owner, "activation", activation, tuple(ACTIVATIONS))
        self.dropout = check_probability(owner, "dropout", dropout)
        self.weight_norm = check_bool(owner, "weight_norm", weight_norm)
        self.token_dropout = check_probability(owner, "token_dropout", token_dropout)
        options = dict(scorer_options or {})
        if scorer is None:
            if options:
                raise ValueError(f"{owner}: scorer_options need a scorer, got {options}")
            width = self.k * self.hidden
            self.x_projection = nn.Linear(self.x_dim, width, device=device, dtype=dtype)
            self.y_projection = nn.Linear(self.y_dim, width, device=device, dtype=dtype)
            self.glimpse_logits = nn.Linear(width, self.glimpses, device=device, dtype=dtype)
            if self.weight_norm:
                for layer in (self.x_projection, self.y_projection, self.glimpse_logits):
                    normalize_weight(layer)
        else:
            if self.weight_norm:
                raise ValueError(f"{owner}: weight_norm applies to the bilinear logits, not to a scorer")
            built = build_scorer(owner, scorer, (self.x_dim, self.y_dim), self.glimpses, options)
            self.scorer = built.to(device=device, dtype=dtype) if device or dtype else built
        self._record(x_dim=self.x_dim, y_dim=self.y_dim, glimpses=self.glimpses, hidden=self.hidden, k=self.k,
                     softmax=self.softmax, activation=self.activation, dropout=self.dropout,
                     scorer=scorer, scorer_options=options, weight_norm=self.weight_norm,
                     token_dropout=self.token_dropout)  # fmt: skip

    def forward(
        self,
        x: Tensor,
        y: Tensor,
        x_mask: Tensor | None = None,
        y_mask: Tensor | None = None,
        *,
        x_lengths: Tensor | None = None,
        y_lengths: Tensor | None = None,
    ) -> Tensor:
        """The attention maps, ``(*, glimpses, N, M)`` (as `attention`)."""
        return self.attention(x, y, x_mask, y_mask, x_lengths=x_lengths, y_lengths=y_lengths)

    def attention(
        self,
        x: Tensor,
        y: Tensor,
        x_mask: Tensor | None = None,
        y_mask: Tensor | None = None,
        *,
        x_lengths: Tensor | None = None,
        y_lengths: Tensor | None = None,
    ) -> Tensor:
        """``(*, glimpses, N, M)``: each glimpse sums to 1 over its valid pairs (``"row"``: each valid row
        over its valid columns), 0 on every pair with a padded token, 0 where nothing is valid."""
        logits, mask = self._logits(x, y, x_mask, y_mask, x_lengths, y_lengths)
        return self.normalized(logits, mask)

    def normalized(self, logits: Tensor, valid: Tensor | None) -> Tensor:
        """The maps from the raw logits ``(*, G, N, M)`` and the valid pairs ``(*, 1, N, M)``."""
        if self.softmax == "none":
            return logits if valid is None else torch.where(valid, logits, 0)
        dims = (-2, -1) if self.softmax == "joint" else -1
        return masked_softmax(logits, valid, dims)

    def logits(
        self,
        x: Tensor,
        y: Tensor,
        x_mask: Tensor | None = None,
        y_mask: Tensor | None = None,
        *,
        x_lengths: Tensor | None = None,
        y_lengths: Tensor | None = None,
    ) -> Tensor:
        """The logits $L$, ``(*, glimpses, N, M)``, 0 on every pair with a padded token."""
        logits, mask = self._logits(x, y, x_mask, y_mask, x_lengths, y_lengths)
        return logits if mask is None else torch.where(mask, logits, 0)

    def _logits(
        self,
        x: Tensor,
        y: Tensor,
        x_mask: Tensor | None,
        y_mask: Tensor | None,
        x_lengths: Tensor | None,
        y_lengths: Tensor | None,
    ) -> tuple[Tensor, Tensor | None]:
        """The raw logits ``(*, G, N, M)`` and the valid pairs ``(*, 1, N, M)`` (``None``: all valid)."""
        x_mask, y_mask = check_token_pair(
            type(self).__name__, (self.x_dim, self.y_dim), x, y, x_mask, y_mask, x_lengths, y_lengths
        )
        x, y = zero_padding(x, x_mask), zero_padding(y, y_mask)
        if hasattr(self, "scorer"):
            scores = self.scorer(x.unsqueeze(-2), y.unsqueeze(-3))  # (*, N, M, G): every pair
            logits = scores.movedim(-1, -3)
        else:
            logits = bilinear_logits(self.projected(x, "x"), self.projected(y, "y"),
                                     self.glimpse_logits.weight, self.glimpse_logits.bias)  # fmt: skip
        return logits, self.valid_pairs(x, y, x_mask, y_mask)

    def valid_pairs(
        self, x: Tensor, y: Tensor, x_mask: Tensor | None, y_mask: Tensor | None
    ) -> Tensor | None:
        """``(*, 1, N, M)``: the pairs of two real tokens that the maps cover (``None``: all); in training
        with ``token_dropout``, of two kept tokens."""
        leading = torch.broadcast_shapes(x.shape[:-2], y.shape[:-2])
        x_mask = self.kept_tokens(x_mask, leading, x.shape[-2], x.device)
        y_mask = self.kept_tokens(y_mask, leading, y.shape[-2], y.device)
        valid = pair_mask(x_mask, y_mask)
        return None if valid is None else valid.unsqueeze(-3)

    def projected(self, tokens: Tensor, side: Literal["x", "y"]) -> Tensor:
        """$\\sigma(W t + b)$ with dropout in training: ``(*, T, dim) -> (*, T, k·hidden)``."""
        layer = self.x_projection if side == "x" else self.y_projection
        return project(layer, tokens, self.activation, self.dropout, self.training)
