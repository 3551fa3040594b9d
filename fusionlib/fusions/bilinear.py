r"""The full bilinear fusion: one unconstrained weight tensor (Eq. 1 of the BEEF paper).

Axis legend: ``*`` broadcast leading dims, ``i``/``j`` the two inputs' features, ``o`` outputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import functional as F
from .._base import Fusion
from .._layers import activation, apply_layer, dropout
from .._registry import register
from .._validation import check_bool
from ._common import check_activations, check_dropouts

__all__ = ["Bilinear"]


@register("bilinear")
class Bilinear(Fusion):
    r"""Full bilinear fusion $y = \sigma_o(\mathcal{T} \times_1 x \times_2 z + b)$, i.e. $y_o = x^\top T_o z + b_o$.

    The unstructured model every other bilinear fusion factorises: ``input_dims[0] * input_dims[1] *
    output_dim`` weights. Unlike ``torch.nn.Bilinear`` the leading dims broadcast, the computation never
    forms the outer product, and it runs under autocast and exports to ONNX. Binary only.

    Args:
        input_dims: last dimension of the two inputs.
        output_dim: last dimension of the output.
        bias: add a learnt bias (default True).
        activ_output: activation on the output (default ``None``).
        dropout_input: dropout on both inputs.
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        weight: ``(output_dim, input_dims[0], input_dims[1])``, the layout of ``nn.Bilinear``, initialised
            like it: $\mathcal{U}(-1/\sqrt{d_0}, 1/\sqrt{d_0})$.
        bias: ``(output_dim,)`` or ``None``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.Bilinear((26, 256), 7)
        >>> fl.count_parameters(fusion)
        46599
        >>> fusion(torch.randn(8, 26), torch.randn(8, 256)).shape
        torch.Size([8, 7])
    """

    bias: bool
    activ_output: str | None
    dropout_input: float
    dropout_output: float

    max_inputs = 2

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        bias: bool = True,
        activ_output: str | None = None,
        dropout_input: float = 0.0,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, bias=bias, activ_output=activ_output,
            dropout_input=dropout_input, dropout_output=dropout_output,
        )  # fmt: skip
        factory: dict[str, Any] = {"device": device, "dtype": dtype}
        self.weight = nn.Parameter(torch.empty(self.output_dim, *self.input_dims, **factory))
        self.bias_vector = nn.Parameter(torch.empty(self.output_dim, **factory)) if self.bias else None
        self.input_dropout = dropout(self.dropout_input)
        self.output_activation = activation(self.activ_output)
        self.output_dropout = dropout(self.dropout_output)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.input_dims[0])
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias_vector is not None:
            nn.init.uniform_(self.bias_vector, -bound, bound)

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        hp = check_activations(cls.__name__, check_dropouts(cls.__name__, hyperparameters))
        hp["bias"] = check_bool(cls.__name__, "bias", hp["bias"])
        return hp

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        x, y = (apply_layer(self.input_dropout, t) for t in inputs)
        out = F.bilinear(x, y, self.weight, self.bias_vector)
        return apply_layer(self.output_dropout, apply_layer(self.output_activation, out))

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        (d0, d1), out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        return out * d0 * d1 + (out if hp["bias"] else 0)

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        (d0, d1), out, _ = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        # The larger input is contracted with the tensor first, then the smaller with the result.
        return 2 * batch * (out * d0 * d1 + out * min(d0, d1))
