r"""MUTAN and Tucker: Tucker-decomposed bilinear fusions (Ben-Younes et al., 2017).

Axis legend: ``*`` broadcast leading dims, ``r`` rank, ``m`` projected features (``mm_dim``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import functional as F
from .._registry import register
from .._validation import check_positive_int
from ..analytics import linear_flops, linear_parameters, projection_parameters
from ._common import ProjectedFusion, check_projected_hyperparameters

__all__ = ["Mutan", "Tucker"]


@register("mutan")
class Mutan(ProjectedFusion):
    r"""MUTAN fusion: a Tucker core constrained to rank ``R`` slices.

    $$\tilde x_i = W_i x_i + b_i,\qquad
    z = \sum_{r=1}^{R} \prod_{i=1}^{n} \big(A^{(i)}_r \tilde x_i + a^{(i)}_r\big),\qquad
    y = W_o\,\mathrm{norm}(z) + b_o$$

    Equal to `Block` with one chunk and no normalisation. With more than two inputs every rank
    term is the product of ``n`` projections. From "MUTAN: Multimodal Tucker Fusion for Visual Question
    Answering" (ICCV 2017).

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        mm_dim: width of the projected space (default 1600).
        rank: rank of the core's slices (default 15).
        shared: one projection and one merge layer for every input (equal input_dims).
        normalize: signed square root then L2 normalisation before the output layer (default False).
        dropout_input: dropout after the input projections.
        dropout_pre_lin: dropout before the output layer.
        dropout_output: dropout on the output.

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        merges[i]: ``nn.Linear(mm_dim, rank * mm_dim)``, rank the slow index (one if shared).

    Examples:
        >>> import torch, fusionlib as fl
        >>> fusion = fl.Mutan((26, 256), 7, mm_dim=64, rank=5)
        >>> fusion(torch.randn(26), torch.randn(256)).shape
        torch.Size([7])
    """

    rank: int

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 1600,
        rank: int = 15,
        shared: bool = False,
        normalize: bool = False,
        dropout_input: float = 0.0,
        dropout_pre_lin: float = 0.0,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, rank=rank, shared=shared, normalize=normalize,
            dropout_input=dropout_input, dropout_pre_lin=dropout_pre_lin, dropout_output=dropout_output,
        )  # fmt: skip
        factory: dict[str, Any] = {"device": device, "dtype": dtype}
        self._build_common(factory)
        merge_count = 1 if self.shared else len(self.input_dims)
        self.merges = nn.ModuleList(
            nn.Linear(self.mm_dim, self.rank * self.mm_dim, **factory) for _ in range(merge_count)
        )

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        hp = check_projected_hyperparameters(cls.__name__, input_dims, hyperparameters)
        hp["rank"] = check_positive_int(cls.__name__, "rank", hp["rank"])
        return hp

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        projected = self._project(inputs)
        merges = [self.merges[0]] * len(inputs) if self.shared else list(self.merges)
        expanded = [merge(x) for merge, x in zip(merges, projected)]  # (*, r * m) each
        return self._finish(F.rank_pool(F.hadamard(expanded), self.rank))

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim, shared = hp["mm_dim"], hp["shared"]
        merge_count = 1 if shared else len(dims)
        return (
            projection_parameters(dims, mm_dim, shared=shared)
            + merge_count * linear_parameters(mm_dim, hp["rank"] * mm_dim)
            + linear_parameters(mm_dim, out)
        )

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim = hp["mm_dim"]
        per_input = linear_flops(mm_dim, hp["rank"] * mm_dim, batch)
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + len(dims) * per_input + linear_flops(mm_dim, out, batch)


@register("tucker")
class Tucker(ProjectedFusion):
    r"""Tucker fusion: projections followed by a full ``mm_dim``³ bilinear core.

    $$\tilde x = W_1 x + b_1,\quad \tilde y = W_2 y + b_2,\quad
    z = \mathcal{D} \times_1 \tilde x \times_2 \tilde y + d,\quad y = W_o\,\mathrm{norm}(z) + b_o$$

    From "MUTAN" (ICCV 2017), where it is the unconstrained model. Binary only.

    Unlike block.bootstrap.pytorch, the default ``mm_dim`` is 256 (17 M core parameters): the
    reference's 1600 builds 4.1 billion. ``shared=True`` really shares the projection.

    Args:
        input_dims: last dimension of the two inputs.
        output_dim: last dimension of the output.
        mm_dim: width of the projected space (default 256).
        shared: one projection for both inputs (equal input_dims).
        normalize: signed square root then L2 normalisation before the output layer (default False).
        dropout_input: dropout after the input projections.
        dropout_pre_lin: dropout before the output layer.
        dropout_output: dropout on the output.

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

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 256,
        shared: bool = False,
        normalize: bool = False,
        dropout_input: float = 0.0,
        dropout_pre_lin: float = 0.0,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, shared=shared, normalize=normalize,
            dropout_input=dropout_input, dropout_pre_lin=dropout_pre_lin, dropout_output=dropout_output,
        )  # fmt: skip
        factory: dict[str, Any] = {"device": device, "dtype": dtype}
        self._build_common(factory)
        self.core = nn.Parameter(torch.empty(self.mm_dim, self.mm_dim, self.mm_dim, **factory))
        self.core_bias = nn.Parameter(torch.empty(self.mm_dim, **factory))
        self._reset_core()

    def _reset_core(self) -> None:
        bound = 1.0 / math.sqrt(self.mm_dim)
        nn.init.uniform_(self.core, -bound, bound)
        nn.init.uniform_(self.core_bias, -bound, bound)

    def reset_parameters(self) -> None:
        super().reset_parameters()
        self._reset_core()

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        return check_projected_hyperparameters(cls.__name__, input_dims, hyperparameters)

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        x, y = self._project(inputs)
        return self._finish(F.bilinear(x, y, self.core, self.core_bias))

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim = hp["mm_dim"]
        return (
            projection_parameters(dims, mm_dim, shared=hp["shared"])
            + mm_dim**3
            + mm_dim
            + linear_parameters(mm_dim, out)
        )

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim = hp["mm_dim"]
        core = 2 * batch * (mm_dim**3 + mm_dim**2)
        projections = sum(linear_flops(d, mm_dim, batch) for d in dims)
        return projections + core + linear_flops(mm_dim, out, batch)
