r"""MFB and MFH: factorised bilinear pooling and its high-order cascade (Yu et al., 2017, 2018).

Axis legend: ``*`` broadcast leading dims, ``m`` pooled features (``mm_dim``), ``k`` pooling ``factor``
(the fast index of the expanded ``m * k`` features).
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
from .._validation import check_positive_int
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ._common import check_projected_hyperparameters

__all__ = ["MFB", "MFH"]


class _FactorizedFusion(Fusion):
    """Activations and dropouts of MFB and MFH, and the ``factor`` check."""

    mm_dim: int
    factor: int
    activ_input: str | None
    activ_output: str | None
    normalize: bool
    dropout_input: float
    dropout_output: float

    def _build_common(self, stages: int, factory: dict[str, Any]) -> None:
        expanded = self.mm_dim * self.factor
        self.stages = nn.ModuleList(
            InputProjections(self.input_dims, expanded, shared=False, **factory) for _ in range(stages)
        )
        self.linear_out = nn.Linear(stages * self.mm_dim, self.output_dim, **factory)
        self.input_activation = activation(self.activ_input)
        self.output_activation = activation(self.activ_output)
        self.input_dropout = dropout(self.dropout_input)
        self.output_dropout = dropout(self.dropout_output)

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        hp = check_projected_hyperparameters(cls.__name__, input_dims, hyperparameters)
        hp["factor"] = check_positive_int(cls.__name__, "factor", hp["factor"])
        if "order" in hp:
            hp["order"] = check_positive_int(cls.__name__, "order", hp["order"])
        return hp

    def _expand(self, stage: nn.Module, inputs: Sequence[Tensor]) -> list[Tensor]:
        return [apply_layer(self.input_dropout, apply_layer(self.input_activation, p)) for p in stage(inputs)]

    def _pool(self, expanded: Tensor) -> Tensor:
        pooled = F.factor_pool(expanded, self.factor)
        return F.power_normalize(pooled) if self.normalize else pooled

    def _output(self, fused: Tensor) -> Tensor:
        return apply_layer(self.output_dropout, apply_layer(self.output_activation, self.linear_out(fused)))

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        stages = hp.get("order", 1)
        expanded = hp["mm_dim"] * hp["factor"]
        return stages * projection_parameters(dims, expanded, shared=False) + linear_parameters(
            stages * hp["mm_dim"], out
        )

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        stages = hp.get("order", 1)
        expanded = hp["mm_dim"] * hp["factor"]
        projections = stages * sum(linear_flops(d, expanded, batch) for d in dims)
        return projections + linear_flops(stages * hp["mm_dim"], out, batch)


@register("mfb")
class MFB(_FactorizedFusion):
    r"""MFB fusion: the Hadamard product of ``factor * mm_dim`` projections, sum-pooled by ``factor``.

    $$e = \odot_{i=1}^{n}\, \sigma(W_i x_i + b_i) \in \mathbb{R}^{m k},\quad
    z_j = \sum_{k'=1}^{k} e_{j k + k'},\quad y = \sigma_o\big(W_o\,\mathrm{norm}(z) + b_o\big)$$

    Each pooled feature is a rank-``factor`` bilinear form of the inputs. From "Multi-modal Factorized
    Bilinear Pooling with Co-Attention Learning for Visual Question Answering" (ICCV 2017).
    No output activation unless ``activ_output`` asks (the reference applies ReLU by default).

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        mm_dim: number of pooled features (default 1200).
        factor: pooling factor, the rank of each pooled feature (default 2).
        activ_input: activation on each projection (default ``"relu"``, as the reference).
        activ_output: activation on the output (default ``None``).
        normalize: signed square root then L2 normalisation after pooling (default False; the
            paper uses it).
        dropout_input: dropout after the input activations.
        dropout_pre_norm: dropout on the expanded product, before pooling (the reference's name).
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fl.MFB((26, 256), 7, mm_dim=64, factor=5)(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    dropout_pre_norm: float

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 1200,
        factor: int = 2,
        activ_input: str | None = "relu",
        activ_output: str | None = None,
        normalize: bool = False,
        dropout_input: float = 0.0,
        dropout_pre_norm: float = 0.0,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, factor=factor, activ_input=activ_input,
            activ_output=activ_output, normalize=normalize, dropout_input=dropout_input,
            dropout_pre_norm=dropout_pre_norm, dropout_output=dropout_output,
        )  # fmt: skip
        self._build_common(1, {"device": device, "dtype": dtype})
        self.pre_norm_dropout = dropout(self.dropout_pre_norm)

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        expanded = F.hadamard(self._expand(self.stages[0], inputs))
        return self._output(self._pool(apply_layer(self.pre_norm_dropout, expanded)))


@register("mfh")
class MFH(_FactorizedFusion):
    r"""MFH fusion: ``order`` cascaded MFB stages, each multiplied by the previous expanded product.

    $$e_1 = \odot_i\, \sigma(W_{1,i} x_i + b_{1,i}),\quad
    e_p = e_{p-1} \odot \big(\odot_i\, \sigma(W_{p,i} x_i + b_{p,i})\big),\quad
    y = \sigma_o\big(W_o\,[\mathrm{norm}(\mathrm{pool}(e_1)); \dots; \mathrm{norm}(\mathrm{pool}(e_p))] + b_o\big)$$

    From "Beyond Bilinear: Generalized Multimodal Factorized High-order Pooling for Visual Question
    Answering" (TNNLS 2018). ``order=2`` is block.bootstrap.pytorch's MFH.

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        mm_dim: pooled features per stage (default 1200).
        factor: pooling factor (default 2).
        order: number of cascaded stages (default 2).
        activ_input: activation on each projection (default ``"relu"``).
        activ_output: activation on the output (default ``None``).
        normalize: signed square root then L2 normalisation of each stage after pooling (default False).
        dropout_input: dropout after the input activations.
        dropout_pre_lin: dropout on each stage's expanded product, before pooling (the reference's name).
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fl.MFH((26, 256), 7, mm_dim=32, factor=2)(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    order: int
    dropout_pre_lin: float

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 1200,
        factor: int = 2,
        order: int = 2,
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
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, factor=factor, order=order,
            activ_input=activ_input, activ_output=activ_output, normalize=normalize,
            dropout_input=dropout_input, dropout_pre_lin=dropout_pre_lin, dropout_output=dropout_output,
        )  # fmt: skip
        self._build_common(self.order, {"device": device, "dtype": dtype})
        self.pre_lin_dropout = dropout(self.dropout_pre_lin)

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        pooled = []
        previous: Tensor | None = None
        for stage in self.stages:
            factors = self._expand(stage, inputs)
            expanded = F.hadamard(factors if previous is None else [*factors, previous])
            previous = apply_layer(self.pre_lin_dropout, expanded)
            pooled.append(self._pool(previous))
        return self._output(torch.cat(pooled, dim=-1))
