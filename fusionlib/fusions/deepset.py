r"""Deepset: the inputs as a set, projected to one width and pooled over the input axis, then a linear layer
(Zaheer et al., 2017; TorchMultimodal's ``DeepsetFusionModule``).

Axis legend: ``*`` broadcast leading dims (tokens included: never pooled), ``n`` inputs, ``p`` the common
width, ``a`` the attention's hidden width, ``o`` output units (``output_dim``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._missing import zero_absent
from .._registry import register
from ..analytics import linear_flops, linear_parameters
from ..layers import linear_call
from ..plain import apply_activation, copy_linear, copy_linears
from ._weighting import present_softmax

__all__ = ["Deepset", "lp_normalize", "pool_over_inputs", "set_attention", "stack_inputs"]

POOLINGS = ("sum", "mean", "max")
NORMS = ("features", "inputs", "none")


def stack_inputs(projected: Sequence[Tensor]) -> Tensor:
    """The inputs as one set, the input axis second to last: leading dims broadcast first.

    Shape: ``projected[i] (*_i, p)`` -> ``(*, n, p)``.
    """
    return torch.stack(torch.broadcast_tensors(*projected), dim=-2)


def set_attention(
    stacked: Tensor, hidden: nn.Linear, score: nn.Linear, present: Tensor | None = None
) -> Tensor:
    r"""Each input's weight, $\mathrm{softmax}_i\big(w^\top \tanh(A h_i + a) + c\big)$, over the input axis
    (over the present inputs only, with ``present``).

    Shape: ``stacked (*, n, p)``, ``present (*, n)`` bool -> ``(*, n, 1)``.
    """
    scores = linear_call(score, torch.tanh(linear_call(hidden, stacked)))
    if present is None:
        return torch.softmax(scores, dim=-2)
    return present_softmax(scores, present.unsqueeze(-1), dim=-2)


def lp_normalize(stacked: Tensor, norm: str, p: float) -> Tensor:
    r"""$h / \max(\lVert h \rVert_p, \epsilon)$ along the features (each input on its own, ``"features"``)
    or along the input axis (each feature over the inputs, ``"inputs"``); ``"none"`` leaves it.

    An absent input is a row of zeros, which adds nothing to a norm: normalising over the inputs then
    normalises over the present ones. Shape: ``stacked (*, n, p)`` -> ``(*, n, p)``.
    """
    if norm == "none":
        return stacked
    return F.normalize(stacked, p=p, dim=-1 if norm == "features" else -2)


def pool_over_inputs(stacked: Tensor, pooling: str, present: Tensor | None = None) -> Tensor:
    """The set's ``"sum"``, ``"mean"`` or ``"max"`` over the input axis, of the present inputs only with
    ``present`` (none present: 0).

    Shape: ``stacked (*, n, p)``, ``present (*, n)`` bool -> ``(*, p)``.
    """
    if present is None:
        if pooling == "max":
            return stacked.amax(dim=-2)
        return stacked.sum(dim=-2) if pooling == "sum" else stacked.mean(dim=-2)
    mask = present.unsqueeze(-1)
    if pooling == "max":
        lowest = torch.finfo(stacked.dtype).min
        pooled = torch.where(mask, stacked, lowest).amax(dim=-2)
        return torch.where(mask.any(dim=-2), pooled, 0)
    total = torch.where(mask, stacked, 0).sum(dim=-2)
    if pooling == "sum":
        return total
    return total / mask.sum(dim=-2).clamp_min(1).to(total.dtype)


def _check_exponent(owner: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{owner}: {name} must be a positive number, got {value!r}")
    return float(value)


@register("deepset")
class Deepset(Fusion):
    r"""Deepset fusion: the inputs as a set, $y = W_o\, \mathrm{pool}_i\, w_i\, \mathrm{norm}(h_i) + b_o$.

    $$h_i = W_i x_i + b_i \in \mathbb{R}^p,\qquad
    w = \mathrm{softmax}_i\big(v^\top \tanh(A h_i + a) + c\big),\qquad
    y = W_o\, \mathrm{pool}_{i=1}^{n}\, w_i\, \mathrm{norm}_p(h_i) + b_o$$

    Permutation-invariant over the inputs (weights aside, which belong to each input): each is projected
    to the common width ``p`` (``mm_dim``; by default the smallest input width), optionally weighted by
    an attention over the inputs (``attention``), L_p-normalised along the features or along the inputs
    (``norm``), pooled over the inputs (``pooling``: sum, mean or max), then mapped to ``output_dim``.
    The pooling is always over the input axis: inputs with tokens, ``(B, T, d_i)``, give ``(B, T, o)``,
    every token fused on its own. TorchMultimodal's ``DeepsetFusionModule`` with its ``mlp`` a
    ``Linear(p, output_dim)``: ``project=True`` is its ``use_auto_mapping``, ``norm="inputs"`` its
    ``modality_normalize``. One difference: it weights, then normalises, and normalising $w_i h_i$ along
    the features divides $w_i$ out, so that with its default normalisation its attention changes nothing
    and learns nothing; fusionlib normalises, then weights.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        projections.linears[i]: ``nn.Linear(input_dims[i], p)`` (none with ``project=False``).
        attention_hidden, attention_score: ``nn.Linear(p, a)`` and ``nn.Linear(a, 1)`` (with ``attention``).
        linear_out: ``nn.Linear(p, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> dims = {"image": 128, "text": 256, "audio": 64}
        >>> fusion = fl.create("deepset", input_dims=dims, output_dim=10, attention=True)
        >>> fl.count_parameters(fusion)
        31627
        >>> tokens = {name: torch.randn(2, 7, d) for name, d in dims.items()}  # 7 tokens each
        >>> fusion(tokens).shape  # pooled over the 3 inputs, never over the tokens
        torch.Size([2, 7, 10])
    """

    mm_dim: int | None = options.optional_size(
        doc="the common width p of the projections (None: the smallest input width)",
        role=("projection_width", "merged_width"),
    )
    project: bool = options.flag(
        default=True,
        doc="project each input to the common width (False: the inputs are the set as they are, and must "
        "share one width)",
    )
    attention: bool = options.flag(default=False, doc="weight each input by an attention over the inputs")
    attention_dim: int | None = options.optional_size(
        doc="the attention's hidden width (None: p // 2, at least 1)", examples=(None, 3)
    )
    norm: str = options.choice(
        default="features",
        choices=NORMS,
        doc="L_p normalisation of each input along its features, of each feature along the inputs, or none",
    )
    norm_p: float = options.value(
        default=2.0,
        doc="the exponent p of the normalisation",
        check=_check_exponent,
        examples=(2.0, 1.0),
    )
    pooling: str = options.choice(default="sum", choices=POOLINGS, doc="the pooling over the inputs")
    dropout_input: float = options.probability(
        default=0.0, doc="dropout on each projection", role="input_dropout"
    )
    activ_output: str | None = options.activation(
        default=None, doc="activation after the output layer", role="output_activation"
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "attention": True, "dropout_input": 0.1}
    # The score's bias is added to every input's score: the softmax over the inputs cancels it. It stays for
    # TorchMultimodal's layout (its Linear(a, 1) has one) and count.
    zero_gradient_parameters = ("attention_score.bias",)
    benchmark_settings = {"beef": {"attention": True}, "vqa": {"attention": True}}

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        if not hyperparameters["project"]:
            if len(set(input_dims)) != 1:
                raise ValueError(
                    f"Deepset: project=False uses the inputs as the set, so input_dims must be equal, "
                    f"got {list(input_dims)}"
                )
            if hyperparameters["mm_dim"] not in (None, input_dims[0]):
                raise ValueError(
                    f"Deepset: project=False keeps the inputs' width {input_dims[0]}, got "
                    f"mm_dim={hyperparameters['mm_dim']}"
                )
        return hyperparameters

    def set_width(self) -> int:
        """The common width ``p``."""
        return _set_width(tuple(self.input_dims), self._hyperparameters)

    def projection_width(self) -> int | None:
        return self.set_width() if self.project else None

    def merged_width(self) -> int:
        return self.set_width()

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        if self.attention:
            width = self.set_width()
            hidden = _attention_width(width, self.attention_dim)
            self.attention_hidden = nn.Linear(width, hidden, device=device, dtype=dtype)
            self.attention_score = nn.Linear(hidden, 1, device=device, dtype=dtype)

    absent_inputs = (
        "excluded exactly: the attention's softmax, the normalisation and the pooling run over the present "
        "inputs (as a deepset built without the absent ones; none present: the output layer's bias)"
    )
    placeholder_inputs = ()

    def merge(self, projected: list[Tensor]) -> Tensor:
        return self._pooled(stack_inputs(projected), None)

    def fuse_absent(self, inputs: Sequence[Tensor], present: Tensor) -> Tensor:
        stacked = stack_inputs(self.input_stage(zero_absent(inputs, present)))
        stacked = torch.where(present.unsqueeze(-1), stacked, 0)  # a projection's bias is not an input
        return self.output_stage(self._pooled(stacked, present))

    def _pooled(self, stacked: Tensor, present: Tensor | None) -> Tensor:
        # Normalised first, then weighted: normalising w_i h_i along its features would divide w_i out.
        normalised = lp_normalize(stacked, self.norm, self.norm_p)
        if self.attention:
            weights = set_attention(stacked, self.attention_hidden, self.attention_score, present)
            normalised = normalised * weights
        return pool_over_inputs(normalised, self.pooling, present)

    def plain_formulation(self) -> nn.Module:
        return PlainDeepset(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        width = _set_width(dims, hp)
        count = sum(linear_parameters(d, width) for d in dims) if hp["project"] else 0
        if hp["attention"]:
            hidden = _attention_width(width, hp["attention_dim"])
            count += linear_parameters(width, hidden) + linear_parameters(hidden, 1)
        return count + linear_parameters(width, out)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        width = _set_width(dims, hp)
        flops = sum(linear_flops(d, width, batch) for d in dims) if hp["project"] else 0
        if hp["attention"]:
            hidden = _attention_width(width, hp["attention_dim"])
            flops += len(dims) * (linear_flops(width, hidden, batch) + linear_flops(hidden, 1, batch))
        return flops + linear_flops(width, out, batch)


def _set_width(dims: tuple[int, ...], hp: dict[str, Any]) -> int:
    return int(hp["mm_dim"] or min(dims)) if hp["project"] else dims[0]


def _attention_width(width: int, attention_dim: int | None) -> int:
    return attention_dim if attention_dim is not None else max(width // 2, 1)


class PlainDeepset(nn.Module):
    """TorchMultimodal's formulation, in fusionlib's order (normalised, then weighted): ``nn.Linear``
    projections, ``torch.stack`` on dim 1, the attention as an ``nn.Sequential`` ending in a softmax over
    dim -2, ``F.normalize``, a reduction over dim 1, the output ``nn.Linear``."""

    def __init__(self, fusion: Deepset) -> None:
        super().__init__()
        projections: Any = fusion.projections
        self.projections = None if projections is None else copy_linears(projections.linears)
        self.attention = (
            nn.Sequential(
                copy_linear(fusion.attention_hidden.weight, fusion.attention_hidden.bias),
                nn.Tanh(),
                copy_linear(fusion.attention_score.weight, fusion.attention_score.bias),
                nn.Softmax(dim=-2),
            )
            if fusion.attention
            else None
        )
        linear_out: Any = fusion.linear_out
        self.linear_out = copy_linear(linear_out.weight, linear_out.bias)
        self.norm, self.norm_p, self.pooling = fusion.norm, fusion.norm_p, fusion.pooling
        self.activ_output = fusion.activ_output

    def forward(self, *inputs: Tensor) -> Tensor:
        projected = (
            list(inputs) if self.projections is None else [p(x) for p, x in zip(self.projections, inputs)]
        )
        stacked = torch.stack(projected, dim=1)
        members = stacked
        if self.norm != "none":
            members = F.normalize(stacked, p=self.norm_p, dim=2 if self.norm == "features" else 1)
        if self.attention is not None:
            members = members * self.attention(stacked)
        if self.pooling == "max":
            pooled = torch.amax(members, dim=1)
        else:
            pooled = torch.sum(members, dim=1) if self.pooling == "sum" else torch.mean(members, dim=1)
        return apply_activation(self.activ_output, self.linear_out(pooled))
