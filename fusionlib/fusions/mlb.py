r"""MLB and LinearSum: one projection per input, combined elementwise (Kim et al., 2017).

Axis legend: ``*`` broadcast leading dims, ``m`` projected features (``mm_dim``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import functional as F
from .._base import Fusion
from .._layers import InputProjections, activation, apply_layer, dropout
from .._registry import register
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ._common import check_projected_hyperparameters

__all__ = ["MLB", "LinearSum"]


class _ElementwiseFusion(Fusion):
    """Project, activate, drop out, combine elementwise, normalise, output layer, activate, drop out."""

    mm_dim: int
    activ_input: str | None
    activ_output: str | None
    normalize: bool
    dropout_input: float
    dropout_pre_lin: float
    dropout_output: float

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 1200,
        activ_input: str | None = "relu",
        activ_output: str | None = None,
        normalize: bool = False,
        dropout_input: float = 0.0,
        dropout_pre_lin: float = 0.0,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, activ_input=activ_input, activ_output=activ_output,
            normalize=normalize, dropout_input=dropout_input, dropout_pre_lin=dropout_pre_lin,
            dropout_output=dropout_output,
        )  # fmt: skip
        factory: dict[str, Any] = {"device": device, "dtype": dtype}
        self.projections = InputProjections(self.input_dims, self.mm_dim, shared=False, **factory)
        self.linear_out = nn.Linear(self.mm_dim, self.output_dim, **factory)
        self.input_activation = activation(self.activ_input)
        self.output_activation = activation(self.activ_output)
        self.input_dropout = dropout(self.dropout_input)
        self.pre_lin_dropout = dropout(self.dropout_pre_lin)
        self.output_dropout = dropout(self.dropout_output)

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        return check_projected_hyperparameters(cls.__name__, input_dims, hyperparameters)

    def combine(self, projected: list[Tensor]) -> Tensor:
        raise NotImplementedError

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        projected = [
            apply_layer(self.input_dropout, apply_layer(self.input_activation, p))
            for p in self.projections(inputs)
        ]
        fused = self.combine(projected)
        if self.normalize:
            fused = F.power_normalize(fused)
        out = self.linear_out(apply_layer(self.pre_lin_dropout, fused))
        return apply_layer(self.output_dropout, apply_layer(self.output_activation, out))

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim = hp["mm_dim"]
        return projection_parameters(dims, mm_dim, shared=False) + linear_parameters(mm_dim, out)

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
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

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        mm_dim: width of the projected space (default 1200).
        activ_input: activation on each projection (default ``"relu"``, as the reference; ``None`` off).
        activ_output: activation on the output (default ``None``).
        normalize: signed square root then L2 normalisation of the product (default False).
        dropout_input: dropout after the input activations.
        dropout_pre_lin: dropout before the output layer.
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.MLB((26, 256, 10), 7, mm_dim=64)
        >>> fusion(torch.randn(2, 5, 26), torch.randn(2, 1, 256), torch.randn(10)).shape
        torch.Size([2, 5, 7])
    """

    def combine(self, projected: list[Tensor]) -> Tensor:
        return F.hadamard(projected)


@register("linear_sum")
class LinearSum(_ElementwiseFusion):
    r"""LinearSum fusion: the sum of the projections, a linear (not bilinear) baseline.

    $$z = \sum_{i=1}^{n} \sigma(W_i x_i + b_i),\qquad y = \sigma_o\big(W_o\,\mathrm{norm}(z) + b_o\big)$$

    The options are MLB's (default ``mm_dim`` 1200, ReLU on the projections, no output activation).

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        mm_dim: width of the projected space (default 1200).
        activ_input: activation on each projection (default ``"relu"``).
        activ_output: activation on the output (default ``None``).
        normalize: signed square root then L2 normalisation of the sum (default False).
        dropout_input: dropout after the input activations.
        dropout_pre_lin: dropout before the output layer.
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fl.LinearSum((26, 256), 7, mm_dim=64)(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    def combine(self, projected: list[Tensor]) -> Tensor:
        return sum(projected[1:], projected[0])
