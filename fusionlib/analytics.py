"""Counting what a fusion costs: parameters of a built module, and closed-form helpers."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

from torch import nn

__all__ = [
    "count_parameters",
    "linear_flops",
    "linear_parameters",
    "mlp_flops",
    "mlp_parameters",
    "projection_parameters",
]


def count_parameters(module: nn.Module, *, trainable_only: bool = False) -> int:
    """Number of parameters of ``module``, computed now; a weight shared by several layers counts once.

    Buffers (such as MCB's sketches) are not parameters and are not counted.
    """
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def linear_parameters(in_features: int, out_features: int, *, bias: bool = True) -> int:
    """Parameters of ``nn.Linear(in_features, out_features)``."""
    return (in_features + int(bias)) * out_features


def linear_flops(in_features: int, out_features: int, batch: int = 1) -> int:
    """Forward FLOPs of a linear layer on ``batch`` rows: 2 per multiply-accumulate."""
    return 2 * batch * in_features * out_features


def mlp_parameters(widths: Sequence[int]) -> int:
    """Parameters of the ``nn.Linear`` layers ``widths[0] -> widths[1] -> ... -> widths[-1]``."""
    return sum(linear_parameters(i, o) for i, o in itertools.pairwise(widths))


def mlp_flops(widths: Sequence[int], batch: int = 1) -> int:
    """Forward FLOPs of those layers on ``batch`` rows."""
    return sum(linear_flops(i, o, batch) for i, o in itertools.pairwise(widths))


def projection_parameters(input_dims: Sequence[int], out_features: int, *, shared: bool) -> int:
    """Parameters of one linear projection per input (one in all when ``shared``)."""
    dims = input_dims[:1] if shared else input_dims
    return sum(linear_parameters(dim, out_features) for dim in dims)
