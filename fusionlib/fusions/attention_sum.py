r"""AttentionSum: each input projected to one width, summed with weights a softmax over the inputs gives
(TorchMultimodal's ``AttentionFusionModule``).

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
from ..layers import linear_call
from ..plain import copy_linear, copy_linears
from ._weighting import concatenated_linear, present_softmax, weighted_sum

__all__ = ["AttentionSum", "attention_sum", "modality_weights"]


def modality_weights(inputs: Sequence[Tensor], attention: nn.Linear, present: Tensor | None = None) -> Tensor:
    r"""$w = \mathrm{softmax}_i(W_a [x_1; \dots; x_n] + b_a)$, one weight per input; with ``present``, the
    softmax runs over the present inputs only (an absent one weighs 0; none present: all 0).

    Shape: ``inputs[i] (*_i, d_i)``, ``present (*, n)`` bool -> ``(*, n)``.
    """
    logits = concatenated_linear(inputs, attention)
    if present is None:
        return torch.softmax(logits, dim=-1)
    return present_softmax(logits, present, dim=-1)


def attention_sum(
    inputs: Sequence[Tensor],
    attention: nn.Linear,
    encodings: Sequence[nn.Module],
    present: Tensor | None = None,
) -> Tensor:
    r"""$y = \sum_i w_i (W_i x_i + b_i)$ with the weights of `modality_weights`.

    Shape: ``inputs[i] (*_i, d_i)``, ``present (*, n)`` bool -> ``(*, o)``.
    """
    weights = modality_weights(inputs, attention, present)
    projected = [linear_call(encoding, x) for encoding, x in zip(encodings, inputs)]
    return weighted_sum(projected, weights.unsqueeze(-1))


@register("attention_sum")
class AttentionSum(Fusion):
    r"""AttentionSum fusion: $y = \sum_i w_i (W_i x_i + b_i)$, $w = \mathrm{softmax}_i(W_a [x_1; \dots; x_n] + b_a)$.

    $$w = \mathrm{softmax}\big(W_a [x_1; \dots; x_n] + b_a\big) \in \Delta^{n-1},\qquad
    y = \sum_{i=1}^{n} w_i \,(W_i x_i + b_i)$$

    One scalar weight per input and sample, computed from the inputs themselves; the output is a convex
    combination of the inputs' projections to ``output_dim``, so it is the projection itself when only one
    input is present, and that vector when every projection is the same. TorchMultimodal's
    ``AttentionFusionModule`` with ``encoding_projection_dim = output_dim``; its inputs come by name in
    sorted order, fusionlib's in the declared order (`fusionlib.Fusion`, "Named modalities").

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        attention: ``nn.Linear(sum(input_dims), n)``, the weights' logits.
        encodings[i]: ``nn.Linear(input_dims[i], output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.create("attention_sum", input_dims={"image": 128, "text": 256, "audio": 64}, output_dim=64)
        >>> fl.count_parameters(fusion)
        30211
        >>> inputs = {"text": torch.randn(8, 256), "audio": torch.randn(8, 64), "image": torch.randn(8, 128)}
        >>> fusion(inputs).shape, fusion.weights(inputs).shape
        (torch.Size([8, 64]), torch.Size([8, 3]))
    """

    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5}
    benchmark_settings = {"beef": {}, "vqa": {}}

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        # In TorchMultimodal's order (the attention, then the projections), so a seed gives its weights.
        factory: dict[str, Any] = {"device": device, "dtype": dtype}
        self.attention = nn.Linear(sum(self.input_dims), len(self.input_dims), **factory)
        self.encodings = nn.ModuleList(nn.Linear(dim, self.output_dim, **factory) for dim in self.input_dims)

    absent_inputs = (
        "excluded exactly: the softmax runs over the present inputs, an absent one is 0 in the weights' "
        "input (one present: its projection; none: zeros)"
    )
    placeholder_inputs = ()

    def merge(self, projected: list[Tensor]) -> Tensor:
        # No projection stage: merge gets the inputs as they came.
        return attention_sum(projected, self.attention, list(self.encodings))

    def fuse_absent(self, inputs: Sequence[Tensor], present: Tensor) -> Tensor:
        filled = zero_absent(inputs, present)
        return self.output_stage(attention_sum(filled, self.attention, list(self.encodings), present))

    def weights(
        self,
        *inputs: Tensor | Sequence[Tensor] | Mapping[str, Tensor | None] | None,
        present: Tensor | Mapping[str, Tensor] | None = None,
        **named: Tensor | None,
    ) -> Tensor:
        """Each input's weight, ``(*, n)`` in the declared order, summing to 1 over the (present) inputs;
        called as the fusion is (by position or by name)."""
        inputs = call_inputs(type(self).__name__, inputs, named)
        filled, mask = self.checked_presence(inputs, present, drop=False)
        if mask is None:
            return modality_weights(filled, self.attention)
        return modality_weights(zero_absent(filled, mask), self.attention, mask)

    def plain_formulation(self) -> nn.Module:
        return PlainAttentionSum(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        return linear_parameters(sum(dims), len(dims)) + sum(linear_parameters(d, out) for d in dims)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        return linear_flops(sum(dims), len(dims), batch) + sum(linear_flops(d, out, batch) for d in dims)


class PlainAttentionSum(nn.Module):
    """TorchMultimodal's formulation: ``torch.cat``, ``nn.Linear`` and softmax, each projection weighted
    by its column, a stack and a sum."""

    def __init__(self, fusion: AttentionSum) -> None:
        super().__init__()
        self.attention = copy_linear(fusion.attention.weight, fusion.attention.bias)
        self.encodings = copy_linears(fusion.encodings)

    def forward(self, *inputs: Tensor) -> Tensor:
        weights = torch.softmax(self.attention(torch.cat(inputs, dim=-1)), dim=-1)
        projected = [
            weights[:, i].unsqueeze(-1) * p(x) for i, (p, x) in enumerate(zip(self.encodings, inputs))
        ]
        return torch.sum(torch.stack(projected), dim=0)
