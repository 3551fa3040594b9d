"""A fusion of your own, in one module: the gated sum of the "Adding a fusion" documentation page."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

import fusionlib as fl
from fusionlib import options
from fusionlib.analytics import linear_parameters, projection_parameters
from fusionlib.layers import InputProjections
from fusionlib.plain import copy_linear, copy_linears


@fl.register("gated_sum")
class GatedSum(fl.Fusion):
    r"""Gated sum: projections mixed by learnt weights, $z = \sum_i \mathrm{softmax}(a)_i (W_i x_i + b_i)$."""

    mm_dim: int = options.size(
        default=64,
        doc="width of the projections",
        role=("projection_width", "merged_width"),
        examples=range(1, 9),
    )
    normalize: bool = options.flag(default=False, doc="power normalisation of the mix", role="normalization")
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 8}  # noqa: RUF012
    benchmark_settings = {"beef": {"mm_dim": 256}, "vqa": {"mm_dim": 1200}}  # noqa: RUF012

    # Built by the skeleton; annotated for their types (options.built(): not constructor arguments).
    projections: InputProjections = options.built()
    linear_out: nn.Linear = options.built()

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        self.gate_logits = nn.Parameter(torch.empty(len(self.input_dims), device=device, dtype=dtype))
        self.reset_gates()

    def reset_gates(self) -> None:
        nn.init.normal_(self.gate_logits, std=0.1)

    def reset_parameters(self) -> None:
        super().reset_parameters()  # the projections and the output layer
        self.reset_gates()

    def merge(self, projected: list[Tensor]) -> Tensor:
        weights = torch.softmax(self.gate_logits, dim=0)
        mixed = [w * x for w, x in zip(weights, projected)]
        return sum(mixed[1:], mixed[0])

    def plain_formulation(self) -> nn.Module:
        return PlainGatedSum(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        mm_dim = hp["mm_dim"]
        return projection_parameters(dims, mm_dim, shared=False) + len(dims) + linear_parameters(mm_dim, out)


class PlainGatedSum(nn.Module):
    """What a user would write: an ``nn.Linear`` per input, the mix, an ``nn.Linear``."""

    def __init__(self, fusion: GatedSum) -> None:
        super().__init__()
        self.projections = copy_linears(fusion.projections.linears)
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        self.gate_logits = nn.Parameter(fusion.gate_logits.detach().clone())

    def forward(self, *inputs: Tensor) -> Tensor:
        weights = torch.softmax(self.gate_logits, 0)
        mixed = [w * projection(x) for w, projection, x in zip(weights, self.projections, inputs)]
        return self.linear_out(sum(mixed[1:], mixed[0]))
