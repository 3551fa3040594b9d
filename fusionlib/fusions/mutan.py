r"""MUTAN and Tucker: Tucker-decomposed bilinear fusions (Ben-Younes et al., 2017).

Axis legend: ``*`` broadcast leading dims, ``r`` rank, ``m`` projected features (``mm_dim``).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._registry import register
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ..functional import bilinear, hadamard, rank_pool
from ..layers import InputProjections, linear_call
from ..plain import copy_bilinear, copy_linear, copy_linears, reference_power_normalize

__all__ = ["MUTAN", "Mutan", "Tucker"]


class _TuckerFusion(Fusion):
    """What MUTAN and Tucker share: projections to ``mm_dim``, a core, the output layer, the options."""

    mm_dim: int = options.size(
        default=1600,
        doc="width of the projected space",
        role=("projection_width", "merged_width"),
        examples=range(1, 25),
    )
    shared: bool = options.flag(
        default=False,
        doc="one projection (and merge) for every input; equal input_dims",
        role="shared_projection",
    )
    normalize: bool = options.flag(
        default=False,
        doc="signed square root, then L2 normalisation, before the output layer",
        role="normalization",
    )
    dropout_input: float = options.probability(
        default=0.0, doc="dropout after the input projections", role="input_dropout"
    )
    dropout_pre_lin: float = options.probability(
        default=0.0, doc="dropout before the output layer", role="pre_output_dropout"
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    projections: InputProjections = options.built()
    linear_out: nn.Linear = options.built()

    def plain_formulation(self) -> nn.Module:
        return PlainTucker(self)


@register("mutan")
class MUTAN(_TuckerFusion):
    r"""MUTAN fusion: a Tucker core constrained to rank ``R`` slices.

    $$\tilde x_i = W_i x_i + b_i,\qquad
    z = \sum_{r=1}^{R} \prod_{i=1}^{n} \big(A^{(i)}_r \tilde x_i + a^{(i)}_r\big),\qquad
    y = W_o\,\mathrm{norm}(z) + b_o$$

    Equal to `BLOCK` with one chunk and no normalisation. With more than two inputs every rank
    term is the product of ``n`` projections. From "MUTAN: Multimodal Tucker Fusion for Visual Question
    Answering" (ICCV 2017).

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        merges[i]: ``nn.Linear(mm_dim, rank * mm_dim)``, rank the slow index (one if shared).

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.MUTAN((26, 256), 7, mm_dim=64, rank=5)
        >>> fusion(torch.randn(26), torch.randn(256)).shape
        torch.Size([7])
    """

    rank: int = options.size(default=15, doc="rank of the core's slices", examples=range(1, 5))

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 12, "rank": 3, "normalize": True}
    benchmark_settings = {"beef": {"mm_dim": 256, "rank": 5}, "vqa": {"mm_dim": 1600, "rank": 15}}

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        merge_count = 1 if self.shared else len(self.input_dims)
        self.merges = nn.ModuleList(
            nn.Linear(self.mm_dim, self.rank * self.mm_dim, device=device, dtype=dtype)
            for _ in range(merge_count)
        )

    def merge(self, projected: list[Tensor]) -> Tensor:
        merges = [self.merges[0]] * len(projected) if self.shared else list(self.merges)
        expanded = [linear_call(merge, x) for merge, x in zip(merges, projected)]  # (*, r * m) each
        return rank_pool(hadamard(expanded), self.rank)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        mm_dim, shared = hp["mm_dim"], hp["shared"]
        merge_count = 1 if shared else len(dims)
        return (
            projection_parameters(dims, mm_dim, shared=shared)
            + merge_count * linear_parameters(mm_dim, hp["rank"] * mm_dim)
            + linear_parameters(mm_dim, out)
        )

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        mm_dim = hp["mm_dim"]
        per_input = linear_flops(mm_dim, hp["rank"] * mm_dim, batch)
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + len(dims) * per_input + linear_flops(mm_dim, out, batch)


Mutan = MUTAN
"""The former name of `MUTAN` (as block.bootstrap.pytorch names it), kept as an alias."""


@register("tucker")
class Tucker(_TuckerFusion):
    r"""Tucker fusion: projections followed by a full ``mm_dim``³ bilinear core.

    $$\tilde x = W_1 x + b_1,\quad \tilde y = W_2 y + b_2,\quad
    z = \mathcal{D} \times_1 \tilde x \times_2 \tilde y + d,\quad y = W_o\,\mathrm{norm}(z) + b_o$$

    From "MUTAN" (ICCV 2017), where it is the unconstrained model. Binary only.

    Unlike block.bootstrap.pytorch, the default ``mm_dim`` is 256 (17 M core parameters): the
    reference's 1600 builds 4.1 billion. ``shared=True`` really shares the projection.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        core: ``(mm_dim, mm_dim, mm_dim)`` (output, first, second input), init like ``nn.Bilinear``.
        core_bias: ``(mm_dim,)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.Tucker((26, 256), 7, mm_dim=32)
        >>> fusion(torch.randn(4, 26), torch.randn(4, 256)).shape
        torch.Size([4, 7])
    """

    max_inputs = 2
    mm_dim: int = options.size(
        default=256,
        doc="width of the projected space (the core is mm_dim³)",
        role=("projection_width", "merged_width"),
        examples=range(1, 13),
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 7, "dropout_input": 0.1}
    benchmark_settings = {"beef": {"mm_dim": 256}, "vqa": {"mm_dim": 256}}

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        self.core = nn.Parameter(
            torch.empty(self.mm_dim, self.mm_dim, self.mm_dim, device=device, dtype=dtype)
        )
        self.core_bias = nn.Parameter(torch.empty(self.mm_dim, device=device, dtype=dtype))
        self._reset_core()

    def _reset_core(self) -> None:
        bound = 1.0 / math.sqrt(self.mm_dim)
        nn.init.uniform_(self.core, -bound, bound)
        nn.init.uniform_(self.core_bias, -bound, bound)

    def reset_parameters(self) -> None:
        super().reset_parameters()
        self._reset_core()

    def merge(self, projected: list[Tensor]) -> Tensor:
        x, y = projected
        return bilinear(x, y, self.core, self.core_bias)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        mm_dim = hp["mm_dim"]
        return (
            projection_parameters(dims, mm_dim, shared=hp["shared"])
            + mm_dim**3
            + mm_dim
            + linear_parameters(mm_dim, out)
        )

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        mm_dim = hp["mm_dim"]
        core = 2 * batch * (mm_dim**3 + mm_dim**2)
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + core + linear_flops(mm_dim, out, batch)


class PlainTucker(nn.Module):
    """MUTAN (one merge ``nn.Linear`` per input, rank as a view) and Tucker (an ``nn.Bilinear`` core)."""

    def __init__(self, fusion: _TuckerFusion) -> None:
        super().__init__()
        self.normalize, self.shared = fusion.normalize, fusion.shared
        self.projections = copy_linears(fusion.projections.linears)
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        if isinstance(fusion, MUTAN):
            self.rank = fusion.rank
            self.merges = copy_linears(fusion.merges)
        else:
            self.rank = 0
            self.core = copy_bilinear(fusion.core, fusion.core_bias)  # type: ignore[arg-type]

    def forward(self, *inputs: Tensor) -> Tensor:
        projections = [self.projections[0]] * len(inputs) if self.shared else list(self.projections)
        projected = [projection(x) for projection, x in zip(projections, inputs)]
        if self.rank:
            merges = [self.merges[0]] * len(inputs) if self.shared else list(self.merges)
            m = merges[0](projected[0])
            for merge, x in zip(merges[1:], projected[1:]):
                m = m * merge(x)
            z = torch.sum(m.view(m.shape[0], self.rank, -1), 1)
        else:
            z = self.core(projected[0], projected[1])
        if self.normalize:
            z = reference_power_normalize(z)
        return self.linear_out(z)
