r"""The full bilinear fusion: one unconstrained weight tensor (Eq. 1 of the BEEF paper).

Axis legend: ``*`` broadcast leading dims, ``i``/``j`` the two inputs' features, ``o`` outputs.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._registry import register
from ..functional import bilinear
from ..plain import apply_activation, copy_bilinear

__all__ = ["Bilinear"]


@register("bilinear")
class Bilinear(Fusion):
    r"""Full bilinear fusion $y = \sigma_o(\mathcal{T} \times_1 x \times_2 z + b)$, i.e. $y_o = x^\top T_o z + b_o$.

    The unstructured model every other bilinear fusion factorises: ``input_dims[0] * input_dims[1] *
    output_dim`` weights. Unlike ``torch.nn.Bilinear`` the leading dims broadcast, the computation never
    forms the outer product, and it runs under autocast and exports to ONNX. Binary only.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        weight: ``(output_dim, input_dims[0], input_dims[1])``, the layout of ``nn.Bilinear``, initialised
            like it: $\mathcal{U}(-1/\sqrt{d_0}, 1/\sqrt{d_0})$.
        bias: ``(output_dim,)``, or ``None`` with ``bias=False`` (``fusion.hyperparameters()["bias"]``
            is the option).

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.Bilinear((26, 256), 7)
        >>> fl.count_parameters(fusion)
        46599
        >>> fusion(torch.randn(8, 26), torch.randn(8, 256)).shape
        torch.Size([8, 7])
    """

    bias: bool = options.flag(
        default=True, doc="add a learnt bias (the tensor is then the attribute bias)", role=()
    )
    activ_output: str | None = options.activation(
        default=None, doc="activation on the output", role="output_activation"
    )
    dropout_input: float = options.probability(
        default=0.0, doc="dropout on both inputs", role="input_dropout"
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    max_inputs = 2
    small_config = {"input_dims": (6, 9), "output_dim": 5, "dropout_input": 0.1}
    benchmark_settings = {
        "beef": {},
        "vqa": "a full 2400 x 2048 x 3000 core has 14.7 billion parameters",
    }

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        self.weight = nn.Parameter(torch.empty(self.output_dim, *self.input_dims, device=device, dtype=dtype))
        # The option is a bool; the tensor takes its name, as in nn.Bilinear (None without a bias).
        bias = nn.Parameter(torch.empty(self.output_dim, device=device, dtype=dtype))
        del self.bias  # the option's value, which the tensor replaces
        self.register_parameter("bias", bias if self._hyperparameters["bias"] else None)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.input_dims[0])
        nn.init.uniform_(self.weight, -bound, bound)
        if (bias := self.bias_tensor()) is not None:
            nn.init.uniform_(bias, -bound, bound)

    def merge(self, projected: list[Tensor]) -> Tensor:
        x, y = projected
        return bilinear(x, y, self.weight, self.bias_tensor())

    def bias_tensor(self) -> Tensor | None:
        """The bias (``self.bias``, which type checkers read as the option ``bias``, a bool), or None."""
        return self._parameters["bias"]

    def migrate_state_dict(self, state_dict: dict[str, Any], prefix: str) -> None:
        # fusionlib 0.1 called the bias tensor bias_vector.
        if f"{prefix}bias_vector" in state_dict:
            state_dict[f"{prefix}bias"] = state_dict.pop(f"{prefix}bias_vector")

    def plain_formulation(self) -> nn.Module:
        return PlainBilinear(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        d0, d1 = dims
        return out * d0 * d1 + (out if hp["bias"] else 0)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        d0, d1 = dims
        # The larger input is contracted with the tensor first, then the smaller with the result.
        return 2 * batch * (out * d0 * d1 + out * min(d0, d1))


class PlainBilinear(nn.Module):
    """The full bilinear fusion through ``nn.Bilinear`` (BEEF's code)."""

    def __init__(self, fusion: Bilinear) -> None:
        super().__init__()
        self.bilinear = copy_bilinear(fusion.weight, fusion.bias_tensor())
        self.activ_output = fusion.hyperparameters()["activ_output"]

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        return apply_activation(self.activ_output, self.bilinear(x, y))
