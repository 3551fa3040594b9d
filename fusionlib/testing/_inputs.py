"""Random inputs matching a fusion's ``input_dims``."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn


def make_inputs(
    fusion: nn.Module,
    leading_shapes: Sequence[Sequence[int]] | Sequence[int] = (),
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    seed: int = 0,
    requires_grad: bool = False,
) -> list[Tensor]:
    """One standard-normal tensor per input of ``fusion``, of shape ``(*leading, input_dims[i])``.

    ``leading_shapes`` is either one leading shape for every input or one shape per input.
    """
    dims: tuple[int, ...] = tuple(fusion.input_dims)  # type: ignore[arg-type]
    shapes: list[tuple[int, ...]]
    if len(leading_shapes) > 0 and not isinstance(leading_shapes[0], int):
        shapes = [tuple(shape) for shape in leading_shapes]  # type: ignore[arg-type]
    else:
        shapes = [tuple(leading_shapes)] * len(dims)  # type: ignore[arg-type]
    generator = torch.Generator().manual_seed(seed)
    tensors = [
        torch.randn(*shape, dim, generator=generator, dtype=torch.float64) for shape, dim in zip(shapes, dims)
    ]
    return [t.to(dtype=dtype, device=device).requires_grad_(requires_grad) for t in tensors]
