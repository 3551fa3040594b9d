r"""MLB and LinearSum: one projection per input, combined elementwise (Kim et al., 2017).

Axis legend: ``*`` broadcast leading dims, ``m`` projected features (``mm_dim``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._missing import column, zero_absent
from .._registry import register
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ..functional import hadamard
from ..layers import InputProjections
from ..plain import apply_activation, copy_linear, copy_linears, reference_power_normalize

__all__ = ["MLB", "LinearSum"]


class _ElementwiseFusion(Fusion):
    """The options, sizes and counts MLB and LinearSum share: they differ only in how they combine."""

    mm_dim: int = options.size(
        default=1200,
        doc="width of the projected space",
        role=("projection_width", "merged_width"),
        examples=range(1, 25),
    )
    activ_input: str | None = options.activation(
        default="relu", doc="activation on each projection", role="input_activation"
    )
    activ_output: str | None = options.activation(
        default=None, doc="activation on the output", role="output_activation"
    )
    normalize: bool = options.flag(
        default=False,
        doc="signed square root, then L2 normalisation, of the combination",
        role="normalization",
    )
    dropout_input: float = options.probability(
        default=0.0, doc="dropout after the input activations", role="input_dropout"
    )
    dropout_pre_lin: float = options.probability(
        default=0.0, doc="dropout before the output layer", role="pre_output_dropout"
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    benchmark_settings = {"beef": {"mm_dim": 256}, "vqa": {"mm_dim": 1200}}

    projections: InputProjections = options.built()
    linear_out: nn.Linear = options.built()

    def plain_formulation(self) -> nn.Module:
        return PlainElementwise(self, summed=isinstance(self, LinearSum))

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        mm_dim = hp["mm_dim"]
        return projection_parameters(dims, mm_dim, shared=False) + linear_parameters(mm_dim, out)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        mm_dim = hp["mm_dim"]
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + linear_flops(mm_dim, out, batch)


@register("mlb")
class MLB(_ElementwiseFusion):
    r"""MLB fusion: low-rank bilinear pooling by the Hadamard product of projections.

    $$z = \odot_{i=1}^{n}\, \sigma(W_i x_i + b_i),\qquad y = \sigma_o\big(W_o\,\mathrm{norm}(z) + b_o\big)$$

    With $\sigma$ the identity, this is a bilinear map whose tensor has CP rank ``mm_dim``.
    From "Hadamard Product for Low-rank Bilinear Pooling" (ICLR 2017).

    Unlike block.bootstrap.pytorch, there is no activation on the output unless ``activ_output`` asks
    (the reference applies ReLU to the output by default, which clips logits).

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.MLB((26, 256, 10), 7, mm_dim=64)
        >>> fusion(torch.randn(2, 5, 26), torch.randn(2, 1, 256), torch.randn(10)).shape
        torch.Size([2, 5, 7])
    """

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 16, "activ_input": "tanh"}

    def merge(self, projected: list[Tensor]) -> Tensor:
        return hadamard(projected)


@register("linear_sum")
class LinearSum(_ElementwiseFusion):
    r"""LinearSum fusion: the sum of the projections, a linear (not bilinear) baseline.

    $$z = \sum_{i=1}^{n} \sigma(W_i x_i + b_i),\qquad y = \sigma_o\big(W_o\,\mathrm{norm}(z) + b_o\big)$$

    The options are MLB's (default ``mm_dim`` 1200, ReLU on the projections, no output activation).

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fl.LinearSum((26, 256), 7, mm_dim=64)(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 16, "normalize": True}
    absent_inputs = "excluded exactly: the sum runs over the present inputs' activated projections"
    placeholder_inputs = ()

    def merge(self, projected: list[Tensor]) -> Tensor:
        return sum(projected[1:], projected[0])

    def fuse_absent(self, inputs: Sequence[Tensor], present: Tensor) -> Tensor:
        projected = self.input_stage(zero_absent(inputs, present))
        kept = [x * column(present, index) for index, x in enumerate(projected)]
        return self.output_stage(self.merge(kept))


class PlainElementwise(nn.Module):
    """MLB and LinearSum written plainly: an ``nn.Linear`` per input, the product (or sum), ``nn.Linear``."""

    def __init__(self, fusion: _ElementwiseFusion, *, summed: bool) -> None:
        super().__init__()
        self.summed, self.normalize = summed, fusion.normalize
        self.activ_input, self.activ_output = fusion.activ_input, fusion.activ_output
        self.projections = copy_linears(fusion.projections.linears)
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)

    def forward(self, *inputs: Tensor) -> Tensor:
        factors = [
            apply_activation(self.activ_input, linear(x)) for linear, x in zip(self.projections, inputs)
        ]
        z = factors[0]
        for factor in factors[1:]:
            z = z + factor if self.summed else z * factor
        if self.normalize:
            z = reference_power_normalize(z)
        return apply_activation(self.activ_output, self.linear_out(z))
