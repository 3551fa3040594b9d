r"""LMF: Low-rank Multimodal Fusion, TFN's linear layer with a rank-``R`` CP weight (Liu et al., 2018).

Axis legend: ``*`` broadcast leading dims, ``r`` rank, ``o`` outputs (``output_dim``).
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._registry import register
from ..analytics import linear_flops

__all__ = ["LMF", "low_rank_fusion"]


def low_rank_fusion(
    inputs: Sequence[Tensor], factors: Sequence[Tensor], weights: Tensor, bias: Tensor
) -> Tensor:
    r"""$y = \sum_r w_r \prod_i \big([1; x_i]^\top F_i^{(r)}\big) + b$: TFN's linear map of
    $\mathrm{vec}(\otimes_i [1; x_i])$ with the weight in CP form, without forming the outer product.

    $[1; x_i]^\top F_i$ is one matrix multiply per input for every rank at once, on the input with a 1
    prepended: multiplying the factor's rows apart ($F_i[0] + x_i^\top F_i[1:]$) would save that copy of
    the input but slice the parameter, and a slice's gradient fills a zero tensor of the factor's size
    (at the VQA sizes that made the training step 3x slower than the authors' code).

    Shape: ``inputs[i] (*_i, d_i)``, ``factors[i] (d_i + 1, r, o)`` (row 0 multiplies the constant 1),
    ``weights (r,)``, ``bias (o,)`` -> ``(*, o)``.
    """
    per_input = []
    for x, factor in zip(inputs, factors):
        extended = torch.nn.functional.pad(x, (1, 0), value=1.0)  # (*, d + 1), the 1 first
        projected = torch.matmul(extended, factor.flatten(1))  # (*, r * o)
        per_input.append(projected.unflatten(-1, factor.shape[1:]))  # (*, r, o)
    product = functools.reduce(operator.mul, per_input)
    # "r, ... r o -> ... o" as (1, r) @ (..., r, o): a batched multiply (a 1-d left operand that needs a
    # gradient becomes an elementwise product and a sum instead).
    return (weights.unsqueeze(0) @ product).squeeze(-2) + bias


@register("lmf")
class LMF(Fusion):
    r"""LMF fusion: a low-rank tensor fusion, $y = \sum_{r=1}^{R} w_r \prod_i [1; x_i]^\top F^{(r)}_i + b$.

    The linear layer of `TFN` on $\mathrm{vec}(\otimes_i [1; x_i])$, whose weight tensor is the CP
    decomposition $\mathcal{W} = \sum_r w_r\, F^{(r)}_1 \otimes \dots \otimes F^{(r)}_n$: parameters
    $R\,O \sum_i (d_i + 1) + R + O$ instead of $O \prod_i (d_i + 1)$, and no outer product is formed.
    From "Efficient Low-rank Multimodal Fusion with Modality-Specific Factors" (ACL 2018).

    Initialised as the authors' code: Xavier-normal factors and rank weights, a zero bias.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        factors[i]: ``(input_dims[i] + 1, rank, output_dim)``; row 0 multiplies the constant 1.
        rank_weights: ``(rank,)``. bias: ``(output_dim,)``.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.create("lmf", input_dims=(4, 16, 64), output_dim=32, rank=4)
        >>> fl.count_parameters(fusion)
        11172
        >>> fusion(torch.randn(8, 4), torch.randn(8, 16), torch.randn(8, 64)).shape
        torch.Size([8, 32])
    """

    rank: int = options.size(
        default=4, doc="rank of the CP decomposition of the weight", examples=range(1, 5)
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "rank": 3}
    benchmark_settings = {"beef": {"rank": 4}, "vqa": {"rank": 4}}

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        self.factors = nn.ParameterList(
            torch.empty(dim + 1, self.rank, self.output_dim, device=device, dtype=dtype)
            for dim in self.input_dims
        )
        self.rank_weights = nn.Parameter(torch.empty(self.rank, device=device, dtype=dtype))
        self.bias = nn.Parameter(torch.empty(self.output_dim, device=device, dtype=dtype))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # The authors' code: xavier_normal_ on each (rank, d + 1, o) factor and the (1, rank) weights.
        for factor in self.factors:
            nn.init.xavier_normal_(factor.permute(1, 0, 2))
        nn.init.xavier_normal_(self.rank_weights.view(1, -1))
        nn.init.zeros_(self.bias)

    absent_inputs = (
        "excluded as in TFN: an absent input is 0, so its factors contribute only their first row (the 1's)"
    )
    placeholder_inputs = ()

    def merge(self, projected: list[Tensor]) -> Tensor:
        # The parameters from their dicts: nn.Module's attribute lookup costs as much as an op at batch 1.
        own, factors = self._parameters, self._modules["factors"]._parameters  # type: ignore[union-attr]
        return low_rank_fusion(projected, list(factors.values()), own["rank_weights"], own["bias"])  # type: ignore[arg-type]

    def plain_formulation(self) -> nn.Module:
        return PlainLMF(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        return hp["rank"] * out * sum(d + 1 for d in dims) + hp["rank"] + out

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        rank = hp["rank"]
        # The 1 prepended to each input is a row of its GEMM.
        return sum(linear_flops(d + 1, rank * out, batch) for d in dims) + linear_flops(rank, out, batch)


class PlainLMF(nn.Module):
    """The authors' code: a column of ones, ``matmul`` with each ``(rank, d + 1, o)`` factor, the product,
    ``matmul`` with the ``(1, rank)`` weights, the bias."""

    def __init__(self, fusion: LMF) -> None:
        super().__init__()
        self.factors = nn.ParameterList(f.detach().permute(1, 0, 2).clone() for f in fusion.factors)
        self.fusion_weights = nn.Parameter(fusion.rank_weights.detach().view(1, -1).clone())
        self.fusion_bias = nn.Parameter(fusion.bias.detach().view(1, -1).clone())

    def forward(self, *inputs: Tensor) -> Tensor:
        batch = inputs[0].shape[0]
        ones = torch.ones(batch, 1, dtype=inputs[0].dtype, device=inputs[0].device)
        factors: list[Tensor] = list(self.factors)
        parts = [torch.matmul(torch.cat((ones, x), dim=1), f) for x, f in zip(inputs, factors)]  # (r, b, o)
        fused = functools.reduce(operator.mul, parts)
        return torch.matmul(self.fusion_weights, fused.permute(1, 0, 2)).squeeze(1) + self.fusion_bias
