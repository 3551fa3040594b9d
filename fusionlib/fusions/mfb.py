r"""MFB and MFH: factorised bilinear pooling and its high-order cascade (Yu et al., 2017, 2018).

Axis legend: ``*`` broadcast leading dims, ``m`` pooled features (``mm_dim``), ``k`` pooling ``factor``
(the fast index of the expanded ``m * k`` features).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._registry import register
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ..functional import factor_pool, hadamard, power_normalize
from ..layers import InputProjections, dropout, linear_call
from ..plain import apply_activation, copy_linear, copy_linears, reference_power_normalize

__all__ = ["MFB", "MFH"]


class _FactorizedFusion(Fusion):
    """What MFB and MFH share: options, the expanded projections of every stage, pooling and counts."""

    mm_dim: int = options.size(
        default=1200, doc="number of pooled features (per stage)", role=(), examples=range(1, 13)
    )
    factor: int = options.size(
        default=2, doc="pooling factor: the rank of each pooled feature", examples=range(1, 5)
    )
    activ_input: str | None = options.activation(
        default="relu", doc="activation on each projection", role="input_activation"
    )
    activ_output: str | None = options.activation(
        default=None, doc="activation on the output", role="output_activation"
    )
    normalize: bool = options.flag(
        default=False, doc="signed square root, then L2 normalisation, after pooling", role="normalization"
    )
    dropout_input: float = options.probability(
        default=0.0, doc="dropout after the input activations", role="input_dropout"
    )
    dropout_pre_norm: float = options.probability(
        default=0.0,
        doc="dropout on the expanded product, before pooling",
        role="pre_pool_dropout",
        renamed_from=("dropout_pre_lin",),
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    benchmark_settings = {"beef": {"mm_dim": 256, "factor": 5}, "vqa": {"mm_dim": 1200, "factor": 2}}

    stages: nn.ModuleList = options.built()
    linear_out: nn.Linear = options.built()

    def stage_count(self) -> int:
        """The number of cascaded stages: 1 for MFB."""
        return 1

    def projection_width(self) -> None:
        return None  # each stage has its own projections (built in build, with the output layer)

    def merged_width(self) -> None:
        return None

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        # One nn.Linear per input and stage, as the reference: one per input for all stages would be one
        # matrix multiply in the forward, but its weight gradient is a pathological shape for oneDNN
        # (a (2400 -> 4800) training step at batch 16 took 48 ms against 26 ms for two (2400 -> 2400)).
        # Built before the output layer, in the order (and so with the weights) of fusionlib 0.1.
        expanded = self.mm_dim * self.factor
        self.stages = nn.ModuleList(
            InputProjections(self.input_dims, expanded, shared=False, device=device, dtype=dtype)
            for _ in range(self.stage_count())
        )
        self.linear_out = nn.Linear(
            self.stage_count() * self.mm_dim, self.output_dim, device=device, dtype=dtype
        )
        self.pre_norm_dropout = dropout(self.dropout_pre_norm)

    def input_stage(self, inputs: Sequence[Tensor]) -> list[Tensor]:
        return list(inputs)  # projected, activated and dropped out per stage in _stage

    def _stage(self, stage: InputProjections, inputs: list[Tensor], previous: Tensor | None) -> Tensor:
        """One stage's expanded product ``(*, m * k)``, times the previous stage's (MFH). The dropout on
        the inputs is drawn stage by stage, as the reference draws it: a seed gives its masks."""
        modules: dict[str, Any] = self._modules
        linears = stage._modules["linears"]._modules.values()  # type: ignore[union-attr]
        factors = [linear_call(linear, x) for linear, x in zip(linears, inputs)]
        if (activation := modules.get("input_activation")) is not None:
            factors = [activation.function(x) for x in factors]
        if (dropout := modules.get("input_dropout")) is not None:
            factors = [dropout(x) for x in factors]
        expanded = hadamard(factors if previous is None else [*factors, previous])
        dropout = modules.get("pre_norm_dropout")
        return expanded if dropout is None else dropout(expanded)

    def plain_formulation(self) -> nn.Module:
        return PlainFactorized(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        stages = hp.get("order", 1)
        expanded = hp["mm_dim"] * hp["factor"]
        return stages * projection_parameters(dims, expanded, shared=False) + linear_parameters(
            stages * hp["mm_dim"], out
        )

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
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

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        stages[0].linears[i]: ``nn.Linear(input_dims[i], mm_dim * factor)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fl.MFB((26, 256), 7, mm_dim=64, factor=5)(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 8, "factor": 3, "dropout_pre_norm": 0.1}

    def merge(self, projected: list[Tensor]) -> Tensor:
        return factor_pool(self._stage(self.stages[0], projected, None), self.factor)  # type: ignore[arg-type]


@register("mfh")
class MFH(_FactorizedFusion):
    r"""MFH fusion: ``order`` cascaded MFB stages, each multiplied by the previous expanded product.

    $$e_1 = \odot_i\, \sigma(W_{1,i} x_i + b_{1,i}),\quad
    e_p = e_{p-1} \odot \big(\odot_i\, \sigma(W_{p,i} x_i + b_{p,i})\big),\quad
    y = \sigma_o\big(W_o\,[\mathrm{norm}(\mathrm{pool}(e_1)); \dots; \mathrm{norm}(\mathrm{pool}(e_p))] + b_o\big)$$

    From "Beyond Bilinear: Generalized Multimodal Factorized High-order Pooling for Visual Question
    Answering" (TNNLS 2018). ``order=2`` is block.bootstrap.pytorch's MFH.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        stages[p].linears[i]: ``nn.Linear(input_dims[i], mm_dim * factor)``, input ``i``'s projection in
            stage ``p``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fl.MFH((26, 256), 7, mm_dim=32, factor=2)(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    order: int = options.size(default=2, doc="number of cascaded stages", examples=range(1, 4))

    # tanh: three ReLU'd factors of 16 features leave the second stage with at most one live feature per
    # row, whose normalised value is constant, so its weights' true gradient is exactly 0.
    small_config = {
        "input_dims": (6, 9),
        "output_dim": 5,
        "mm_dim": 8,
        "factor": 2,
        "normalize": True,
        "activ_input": "tanh",
    }

    def stage_count(self) -> int:
        return self.order

    def merge(self, projected: list[Tensor]) -> Tensor:
        pooled = []
        previous: Tensor | None = None
        for stage in self.stages._modules.values():
            previous = self._stage(stage, projected, previous)  # type: ignore[arg-type]
            stage_pooled = factor_pool(previous, self.factor)
            pooled.append(power_normalize(stage_pooled) if self.normalize else stage_pooled)
        return pooled[0] if len(pooled) == 1 else torch.cat(pooled, dim=-1)

    def normalization(self, fused: Tensor) -> Tensor:
        return fused  # each stage was normalised in merge


class PlainFactorized(nn.Module):
    """MFB and MFH written plainly: an ``nn.Linear`` per input and stage, products, a view-sum, ``nn.Linear``."""

    def __init__(self, fusion: _FactorizedFusion) -> None:
        super().__init__()
        self.normalize, self.factor = fusion.normalize, fusion.factor
        self.activ_input, self.activ_output = fusion.activ_input, fusion.activ_output
        stages: list[Any] = list(fusion.stages)
        self.stages = nn.ModuleList(copy_linears(stage.linears) for stage in stages)
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)

    def forward(self, *inputs: Tensor) -> Tensor:
        pooled, previous = [], None
        stages: list[Any] = list(self.stages)
        for stage in stages:
            factors = [apply_activation(self.activ_input, linear(x)) for linear, x in zip(stage, inputs)]
            m = factors[0]
            for factor in factors[1:]:
                m = m * factor
            if previous is not None:
                m = m * previous
            previous = m
            z = torch.sum(m.view(m.shape[0], -1, self.factor), 2)
            pooled.append(reference_power_normalize(z) if self.normalize else z)
        return apply_activation(self.activ_output, self.linear_out(torch.cat(pooled, 1)))
