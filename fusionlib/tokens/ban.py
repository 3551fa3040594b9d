r"""Bilinear attention networks: a residual stack of glimpses over bilinear attention maps (BAN: Kim, Jun
and Zhang, NeurIPS 2018).

$$A = \mathrm{BilinearAttention}(X, Y_0),\qquad
f_g = \mathrm{SumPool}_{k'}\Big(\sum_{i,j} A_{g,i,j}\ \hat X^{(g)}_i \odot \hat Y^{(g)}_j\Big),\qquad
Y_{g} = Y_{g-1} + \mathbf 1_M\,(Q_g f_g + q_g)^\top$$

with $\hat X^{(g)} = \sigma(X U_g^\top + u_g)$, $\hat Y^{(g)} = \sigma(Y_{g-1} V_g^\top + v_g)$ of
$k'K$ channels (``k_pool · hidden``), and $\mathrm{SumPool}_{k'}$ the sum of each group of $k'$
consecutive channels. The maps are computed once, from the initial $Y_0$; each glimpse adds the same
vector to every real token of $Y$. The readout is $Y_G$ or its masked sum over tokens.

Axis legend: ``*`` leading dims, ``N`` tokens of x, ``M`` tokens of y, ``G`` glimpses, ``C = k'·hidden``.
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from torch import Tensor, nn

from .._validation import check_activation, check_bool, check_choice, check_positive_int, check_probability
from ..layers import ACTIVATIONS
from ._checks import check_token_pair
from ._masks import zero_padding
from ._module import TokenModule
from .bilinear_attention import SOFTMAX_CHOICES, BilinearAttention, bilinear_logits, normalize_weight, project

__all__ = ["BAN", "PEERS", "attended_pool"]

READOUTS = ("tokens", "sum", "pooled")

PEERS: dict[str, dict[str, Any]] = {
    # ban-vqa's BanModel: BiAttention(2048, 1280, 1280, 8), per glimpse BCNet(2048, 1280, 1280, k=1) and
    # q_prj FCNet([1280, 1280]); dropout .2 before each layer and .5 on the attention's regions.
    "ban-vqa": {"x_dim": 2048, "y_dim": 1280, "glimpses": 8, "hidden": 1280, "k": 3, "k_pool": 1,
                "weight_norm": True, "dropout": 0.2, "attention_dropout": 0.5},
    # openvqa's BAN (configs/vqa/ban_8.yml): HIDDEN_SIZE 1024, K_TIMES 3, GLIMPSE 8.
    "openvqa": {"x_dim": 2048, "y_dim": 1024, "glimpses": 8, "hidden": 1024, "k": 3, "k_pool": 3,
                "weight_norm": True, "dropout": 0.2, "attention_dropout": 0.5},
    "openvqa-4": {"x_dim": 2048, "y_dim": 1024, "glimpses": 4, "hidden": 1024, "k": 3, "k_pool": 3,
                  "weight_norm": True, "dropout": 0.2, "attention_dropout": 0.5},
    # DrugBAN's BANLayer(v_dim=128, q_dim=128, h_dim=256, h_out=2, k=3) as DrugBAN builds it: one layer,
    # the pooling shares the attention's projections, the glimpses summed, then BatchNorm1d(256); its
    # forward applies no softmax to the maps. x: the drug's atoms, y: the protein's residues.
    "drugban": {"x_dim": 128, "y_dim": 128, "glimpses": 2, "hidden": 256, "k": 3, "shared": True,
                "batch_norm": True, "softmax": "none", "weight_norm": True, "attention_dropout": 0.2},
}  # fmt: skip
"""The peers' configurations `BAN.like` builds; their dropouts sit after each projection here, where the
peers put them before it."""


def attended_pool(x: Tensor, y: Tensor, attention: Tensor, k: int) -> Tensor:
    r"""$f_c = \sum_{i,j} A_{i,j}\, x_{i,c}\, y_{j,c}$, then the sum of each group of ``k`` consecutive
    channels, computed as $\sum_i x_{i,c} (A y)_{i,c}$ (no ``(N, M, C)`` tensor).

    Shape: ``x (*, N, C)``, ``y (*, M, C)``, ``attention (*, N, M)`` -> ``(*, C / k)``.
    """
    pooled = (x * torch.matmul(attention, y)).sum(-2)  # (*, C)
    return pooled.unflatten(-1, (-1, k)).sum(-1)  # "... (h k) -> ... h" with a sum


class _Glimpse(nn.Module):
    """One glimpse's layers: the two projections it pools and the map back to the width of ``y``."""

    x_projection: nn.Linear
    y_projection: nn.Linear
    output: nn.Linear

    def __init__(
        self, x_dim: int, y_dim: int, hidden: int, k_pool: int, device: torch.device | str | None,
        dtype: torch.dtype | None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.x_projection = nn.Linear(x_dim, k_pool * hidden, device=device, dtype=dtype)
        self.y_projection = nn.Linear(y_dim, k_pool * hidden, device=device, dtype=dtype)
        self.output = nn.Linear(hidden, y_dim, device=device, dtype=dtype)


class BAN(TokenModule):
    r"""BAN: ``glimpses`` bilinear attention maps, each pooling the two token sets into a residual update
    of ``y``'s tokens.

    $$A = \mathrm{BilinearAttention}(X, Y),\quad
    Y \leftarrow Y + \mathbf 1_M\,\big(Q_g\, \mathrm{SumPool}_{k'}(\textstyle\sum_{i,j} A_{g,i,j}\,
    \hat X_i \odot \hat Y_j) + q_g\big)^\top\ \text{for } g = 1..G$$

    Padded tokens of either side change nothing (their values, NaN included, are replaced by zeros and get
    zero weight); padded tokens of ``y`` stay zero in the output. ``y_dim`` may differ from ``hidden``.

    Args:
        x_dim: token width of ``x`` (in BAN, the image regions).
        y_dim: token width of ``y`` (in BAN, the question words), kept by the output.
        glimpses: number of maps and residual steps ``G``.
        hidden: ``K``.
        k: rank multiplier of the attention's projections.
        k_pool: rank multiplier of each glimpse's projections ``k'`` (sum-pooled back to ``hidden``).
        readout: ``"tokens"`` (``(*, M, y_dim)``) or ``"sum"``, their masked sum (``(*, y_dim)``); with
            ``shared``, ``"pooled"`` (``(*, hidden)``), its default and only readout.
        shared: DrugBAN's single layer instead of the residual stack: each glimpse pools the attention's
            own projections ($\tilde X, \tilde Y$, ``k`` as its ``k_pool``), the glimpses are summed,
            $f = \sum_g \mathrm{SumPool}_k(\sum_{i,j} A_{g,i,j} \tilde X_i \odot \tilde Y_j)$; no glimpse
            layers, and ``y`` is not updated.
        batch_norm: with ``shared``, ``nn.BatchNorm1d(hidden)`` on the pooled vector, as DrugBAN.
        softmax: the attention's softmax, ``"joint"`` over pairs (BAN) or ``"row"``.
        activation: on every projection, ReLU as in BAN.
        attention_dropout: dropout on the attention's projections (openvqa: 0.5 on x's).
        dropout: dropout on each glimpse's projections.
        weight_norm: every layer's weight as $g\,V/\lVert V\rVert$ with one scalar $g$, as ban-vqa and
            openvqa (`BilinearAttention`).
        token_dropout: in training, each real token of either set is left out of the maps with this
            probability (a row keeps at least one of its real tokens); every token of ``y`` is still
            updated.

    `BAN.like` builds the configurations of ban-vqa and openvqa (`PEERS`), with their parameter counts.

    Shape:
        ``x (*, N, x_dim)``, ``y (*, M, y_dim)``, masks ``(*, N)``, ``(*, M)`` (or lengths ``(*,)``),
        leading dims broadcast -> ``(*, M, y_dim)`` or ``(*, y_dim)``.

    Attributes:
        attention: the `BilinearAttention`, computed once from the initial ``y``.
        glimpse_layers[g]: ``x_projection`` ``nn.Linear(x_dim, k_pool·hidden)``, ``y_projection``
            ``nn.Linear(y_dim, k_pool·hidden)``, ``output`` ``nn.Linear(hidden, y_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> ban = fl.BAN(2048, 1024, glimpses=2, hidden=64, k=3, k_pool=3, readout="sum")
        >>> regions, words = torch.randn(4, 36, 2048), torch.randn(4, 14, 1024)
        >>> ban(regions, words, x_lengths=torch.tensor([36, 20, 5, 0])).shape
        torch.Size([4, 1024])
        >>> maps = ban(regions, words, return_attention=True)[1]
        >>> maps.shape
        torch.Size([4, 2, 36, 14])
    """

    def __init__(
        self,
        x_dim: int,
        y_dim: int,
        glimpses: int = 8,
        hidden: int = 1024,
        k: int = 3,
        k_pool: int = 3,
        readout: Literal["tokens", "sum", "pooled"] | None = None,
        *,
        shared: bool = False,
        batch_norm: bool = False,
        softmax: Literal["joint", "row"] = "joint",
        activation: str | None = "relu",
        attention_dropout: float = 0.0,
        dropout: float = 0.0,
        weight_norm: bool = False,
        token_dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        weight_norm = check_bool(owner, "weight_norm", weight_norm)
        self.x_dim = check_positive_int(owner, "x_dim", x_dim)
        self.y_dim = check_positive_int(owner, "y_dim", y_dim)
        self.glimpses = check_positive_int(owner, "glimpses", glimpses)
        self.hidden = check_positive_int(owner, "hidden", hidden)
        self.k = check_positive_int(owner, "k", k)
        self.k_pool = check_positive_int(owner, "k_pool", k_pool)
        self.shared = check_bool(owner, "shared", shared)
        batch_norm = check_bool(owner, "batch_norm", batch_norm)
        readout = ("pooled" if self.shared else "tokens") if readout is None else readout
        self.readout = check_choice(owner, "readout", readout, READOUTS)
        if (self.readout == "pooled") != self.shared:
            raise ValueError(
                f"{owner}: readout='pooled' goes with shared=True (DrugBAN's single layer), and shared=True "
                f"with readout='pooled'; got readout={self.readout!r}, shared={self.shared}"
            )
        if batch_norm and not self.shared:
            raise ValueError(f"{owner}: batch_norm applies to the pooled vector of shared=True")
        check_choice(owner, "softmax", softmax, SOFTMAX_CHOICES)
        self.activation = check_activation(owner, "activation", activation, tuple(ACTIVATIONS))
        attention_dropout = check_probability(owner, "attention_dropout", attention_dropout)
        self.dropout = check_probability(owner, "dropout", dropout)
        self.token_dropout = check_probability(owner, "token_dropout", token_dropout)
        self.attention = BilinearAttention(self.x_dim, self.y_dim, self.glimpses, self.hidden, self.k,
                                           softmax=softmax, activation=self.activation, dropout=attention_dropout,
                                           weight_norm=weight_norm, token_dropout=self.token_dropout, device=device,
                                           dtype=dtype)  # fmt: skip
        self.glimpse_layers = nn.ModuleList(
            _Glimpse(self.x_dim, self.y_dim, self.hidden, self.k_pool, device=device, dtype=dtype)
            for _ in range(0 if self.shared else self.glimpses)
        )
        self.norm = nn.BatchNorm1d(self.hidden, device=device, dtype=dtype) if batch_norm else None
        if weight_norm:
            for layers in self._glimpses():
                for layer in (layers.x_projection, layers.y_projection, layers.output):
                    normalize_weight(layer)
        self._record(x_dim=self.x_dim, y_dim=self.y_dim, glimpses=self.glimpses, hidden=self.hidden, k=self.k,
                     k_pool=self.k_pool, readout=self.readout, softmax=softmax, activation=self.activation,
                     attention_dropout=attention_dropout, dropout=self.dropout, weight_norm=weight_norm,
                     shared=self.shared, batch_norm=batch_norm, token_dropout=self.token_dropout)  # fmt: skip

    @classmethod
    def like(cls, peer: str, **overrides: Any) -> BAN:
        """The BAN of a peer's configuration (`PEERS`): ``"ban-vqa"`` (hidden 1280, ``k_pool=1``) or
        ``"openvqa"`` (hidden 1024, ``k_pool=3``; ``"openvqa-4"`` with 4 glimpses), or ``"drugban"`` (its
        single shared layer), weight norm on, the same parameters as the peer's attention and glimpse
        layers (a VQA model's word embedding, counter and classifier are not part of ``fl.BAN``).
        ``overrides`` change any option."""
        if peer not in PEERS:
            raise ValueError(f"BAN.like: unknown peer {peer!r}; known: {', '.join(PEERS)}")
        return cls(**{**PEERS[peer], **overrides})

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
    ) -> Tensor | tuple[Tensor, Tensor]:
        """The fused ``y`` (``readout``), and with ``return_attention`` the maps ``(*, G, N, M)`` too."""
        x_mask, y_mask = check_token_pair(
            type(self).__name__, (self.x_dim, self.y_dim), x, y, x_mask, y_mask, x_lengths, y_lengths
        )
        x, y = zero_padding(x, x_mask), zero_padding(y, y_mask)
        if self.shared:
            return self._shared_layer(x, y, x_mask, y_mask, return_attention)
        maps = self.attention(x, y, x_mask, y_mask)  # (*, G, N, M), from the initial y
        for glimpse, layers in enumerate(self._glimpses()):
            x_hat = project(layers.x_projection, x, self.activation, self.dropout, self.training)
            y_hat = project(layers.y_projection, y, self.activation, self.dropout, self.training)
            pooled = attended_pool(x_hat, y_hat, maps.select(-3, glimpse), self.k_pool)  # (*, hidden)
            y = zero_padding(y + layers.output(pooled).unsqueeze(-2), y_mask)  # to every real token
        out = y.sum(-2) if self.readout == "sum" else y
        return (out, maps) if return_attention else out

    def _shared_layer(self, x: Tensor, y: Tensor, x_mask: Tensor | None, y_mask: Tensor | None,
                      return_attention: bool) -> Tensor | tuple[Tensor, Tensor]:  # fmt: skip
        """DrugBAN's layer: the maps and the pooling from the same projections, the glimpses summed."""
        attention = self.attention
        x_hat, y_hat = attention.projected(x, "x"), attention.projected(y, "y")
        logits = bilinear_logits(x_hat, y_hat, attention.glimpse_logits.weight, attention.glimpse_logits.bias)
        maps = attention.normalized(logits, attention.valid_pairs(x, y, x_mask, y_mask))  # (*, G, N, M)
        pooled = torch.stack(
            [attended_pool(x_hat, y_hat, maps.select(-3, g), self.k) for g in range(self.glimpses)]
        ).sum(0)
        if self.norm is not None:
            pooled = self.norm(pooled.reshape(-1, self.hidden)).view(pooled.shape)
        return (pooled, maps) if return_attention else pooled

    def _glimpses(self) -> list[_Glimpse]:
        return list(self.glimpse_layers)  # type: ignore[arg-type]
