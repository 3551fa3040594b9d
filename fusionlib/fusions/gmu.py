r"""GMU: the Gated Multimodal Unit, tanh projections mixed by gates computed from them (Arevalo et al., 2017).

Axis legend: ``*`` broadcast leading dims, ``n`` inputs, ``o`` output units (``output_dim``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._missing import zero_absent
from .._names import call_inputs
from .._registry import register
from ..analytics import linear_flops, linear_parameters
from ..layers import InputProjections
from ..plain import apply_activation, copy_linear, copy_linears
from ._weighting import concatenated_linear, present_softmax, weighted_sum

__all__ = [
    "GMU",
    "gate_logits",
    "gate_weights",
    "gated_mix",
    "present_gate_weights",
    "weighted_sum",
]


def gate_logits(hidden: Sequence[Tensor], gate: nn.Linear) -> Tensor:
    r"""$W_z [h_1; \dots; h_n] (+ b_z)$: ``o`` logits for two inputs, ``n * o`` for more, never expanding
    inputs of different leading shapes (`concatenated_linear`). Shape: ``hidden[i] (*_i, o)`` -> ``(*, o)``
    or ``(*, n * o)``.
    """
    return concatenated_linear(hidden, gate)


def gate_weights(hidden: Sequence[Tensor], gate: nn.Linear) -> Tensor:
    r"""The weight of each input in each output unit, summing to 1 over the inputs.

    Two inputs: $z = \sigma(W_z [h_1; h_2])$ and the weights are $(z, 1 - z)$, the authors' GatedBimodal.
    More: $\mathrm{softmax}_i$ of the ``n`` logit vectors $W_z [h_1; \dots; h_n]$.

    Shape: ``hidden[i] (*_i, o)`` -> ``(*, n, o)``.
    """
    logits = gate_logits(hidden, gate)
    if len(hidden) == 2:
        z = torch.sigmoid(logits)
        return torch.stack([z, 1 - z], dim=-2)
    return torch.softmax(logits.unflatten(-1, (len(hidden), hidden[0].shape[-1])), dim=-2)


def present_gate_weights(hidden: Sequence[Tensor], gate: nn.Linear, present: Tensor) -> Tensor:
    r"""`gate_weights` renormalised over the present inputs: $g'_i = m_i g_i / \sum_j m_j g_j$, and 0
    where no input is present. Shape: ``hidden[i] (*_i, o)``, ``present (*, n)`` bool -> ``(*, n, o)``.

    Computed as a softmax over the present inputs of the gates' scores, $(l, 0)$ for two inputs (whose
    softmax is $(\sigma(l), 1 - \sigma(l))$) and the ``n`` logit vectors for more: renormalising the
    gates themselves gave 0 / 0 once the present input's gate rounded to 0 ($1 - \sigma(l)$ above
    $l \approx 17$ in float32, 6 under bfloat16 autocast), while the scores stay exact."""
    logits = gate_logits(hidden, gate)
    if len(hidden) == 2:
        scores = torch.stack([logits, torch.zeros_like(logits)], dim=-2)
    else:
        scores = logits.unflatten(-1, (len(hidden), hidden[0].shape[-1]))
    return present_softmax(scores, present.unsqueeze(-1), dim=-2)


def gated_mix(hidden: Sequence[Tensor], gate: nn.Linear) -> Tensor:
    r"""$y = \sum_i g_i \odot h_i$ with the gates of `gate_weights`; for two inputs
    $z \odot h_1 + (1 - z) \odot h_2$, computed as one ``lerp`` $h_2 + z \odot (h_1 - h_2)$.

    Shape: ``hidden[i] (*_i, o)`` -> ``(*, o)``.
    """
    if len(hidden) == 2:
        return torch.lerp(hidden[1], hidden[0], torch.sigmoid(gate_logits(hidden, gate)))
    return weighted_sum(hidden, gate_weights(hidden, gate))


@register("gmu")
class GMU(Fusion):
    r"""GMU fusion: $h_i = \tanh(W_i x_i)$ mixed by learnt gates, $y = \sum_i g_i \odot h_i$.

    $$h_i = \sigma(W_i x_i),\qquad z = \mathrm{sigmoid}\big(W_z [h_1; h_2]\big),\qquad
    y = z \odot h_1 + (1 - z) \odot h_2$$

    For two inputs this is the authors' GatedBimodal exactly (no biases, the gate computed from the
    projections); for more, the gates are a softmax over the inputs of ``n`` logit vectors
    $W_z [h_1; \dots; h_n]$. `gates` returns them: which input drove each output unit. From "Gated
    Multimodal Units for Information Fusion" (ICLR 2017 workshop).

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        projections.linears[i]: ``nn.Linear(input_dims[i], output_dim)``.
        gate: ``nn.Linear(n * output_dim, output_dim)`` for two inputs, ``(n * output_dim, n * output_dim)``
            for more.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.create("gmu", input_dims=(4096, 300), output_dim=512)
        >>> fl.count_parameters(fusion)
        2775040
        >>> image, text = torch.randn(8, 4096), torch.randn(8, 300)
        >>> fusion(image, text).shape, fusion.gates(image, text).shape
        (torch.Size([8, 512]), torch.Size([8, 2, 512]))
    """

    activ_input: str | None = options.activation(
        default="tanh", doc="activation on each projection (the authors' tanh)", role="input_activation"
    )
    bias: bool = options.flag(
        default=False,
        doc="biases in the projections and the gate (the authors have none)",
        role="projection_bias",
    )
    dropout_input: float = options.probability(
        default=0.0, doc="dropout on each activated projection", role="input_dropout"
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "dropout_input": 0.1}
    benchmark_settings = {"beef": {}, "vqa": {}}

    projections: InputProjections = options.built()

    def projection_width(self) -> int:
        return self.output_dim

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        count = len(self.input_dims)
        logits = self.output_dim if count == 2 else count * self.output_dim
        self.gate = nn.Linear(count * self.output_dim, logits, bias=self.bias, device=device, dtype=dtype)

    absent_inputs = (
        "excluded exactly: the gates are renormalised over the present inputs (with two inputs, one "
        "absent: the other's projection as it is; none present: zeros)"
    )
    placeholder_inputs = ()

    def merge(self, projected: list[Tensor]) -> Tensor:
        return gated_mix(projected, self._modules["gate"])  # type: ignore[arg-type]

    def fuse_absent(self, inputs: Sequence[Tensor], present: Tensor) -> Tensor:
        hidden = self.input_stage(zero_absent(inputs, present))
        return self.output_stage(weighted_sum(hidden, present_gate_weights(hidden, self.gate, present)))

    def gates(
        self,
        *inputs: Tensor | Sequence[Tensor] | Mapping[str, Tensor | None] | None,
        present: Tensor | Mapping[str, Tensor] | None = None,
        **named: Tensor | None,
    ) -> Tensor:
        """The gate of each input in each output unit, ``(*, n, output_dim)``, summing to 1 over the inputs
        (over the present ones, with ``missing_inputs=True``: 0 for an absent input; eval mode gives the
        weights without dropout on the projections); called as the fusion is (by position or by name)."""
        inputs = call_inputs(type(self).__name__, inputs, named)
        filled, mask = self.checked_presence(inputs, present, drop=False)
        if mask is None:
            return gate_weights(self.input_stage(filled), self.gate)
        return present_gate_weights(self.input_stage(zero_absent(filled, mask)), self.gate, mask)

    def plain_formulation(self) -> nn.Module:
        return PlainGMU(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        bias = hp["bias"]
        logits = out if len(dims) == 2 else len(dims) * out
        projections = sum(linear_parameters(d, out, bias=bias) for d in dims)
        return projections + linear_parameters(len(dims) * out, logits, bias=bias)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        logits = out if len(dims) == 2 else len(dims) * out
        return sum(linear_flops(d, out, batch) for d in dims) + linear_flops(len(dims) * out, logits, batch)


class PlainGMU(nn.Module):
    """The authors' GatedBimodal in PyTorch: ``nn.Linear`` projections, tanh, ``torch.cat``, the gate."""

    def __init__(self, fusion: GMU) -> None:
        super().__init__()
        self.projections = copy_linears(fusion.projections.linears)
        self.gate = copy_linear(fusion.gate.weight, fusion.gate.bias)
        self.activ_input = fusion.activ_input

    def forward(self, *inputs: Tensor) -> Tensor:
        hidden = [apply_activation(self.activ_input, p(x)) for p, x in zip(self.projections, inputs)]
        logits = self.gate(torch.cat(hidden, dim=1))
        if len(hidden) == 2:
            z = torch.sigmoid(logits)
            return z * hidden[0] + (1 - z) * hidden[1]
        weights = torch.softmax(logits.view(logits.shape[0], len(hidden), -1), dim=1)
        return (weights * torch.stack(hidden, dim=1)).sum(1)
