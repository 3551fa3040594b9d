"""Helpers for the plain formulations: a fusion's weights copied into the modules a user would write.

Each fusion's `Fusion.plain_formulation` builds its function the way block.bootstrap.pytorch and the
papers' code write it (one ``nn.Linear`` per input and per chunk, ``nn.Bilinear`` for full cores, a Python
loop over chunks), on ``(batch, d_i)`` inputs; ``fusionlib.bench --compare-naive`` checks that both give
the same values and times them side by side.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .layers import ACTIVATIONS

__all__ = [
    "apply_activation",
    "apply_mlp",
    "chunk_parameters",
    "copy_bilinear",
    "copy_linear",
    "copy_linears",
    "reference_power_normalize",
]


def reference_power_normalize(z: Tensor) -> Tensor:
    """The references' signed square root and L2 normalisation over dim 1."""
    z = torch.sqrt(F.relu(z)) - torch.sqrt(F.relu(-z))
    return F.normalize(z, p=2)


def apply_activation(name: str | None, x: Tensor) -> Tensor:
    """``torch.nn.functional.<name>(x)``, as the references call it; ``None`` leaves ``x``."""
    return x if name is None else ACTIVATIONS[name](x)


def copy_linear(weight: Tensor, bias: Tensor | None) -> nn.Linear:
    """An ``nn.Linear`` holding copies of ``weight`` ``(out, in)`` and ``bias``."""
    linear = nn.Linear(
        weight.shape[1], weight.shape[0], bias=bias is not None, device=weight.device, dtype=weight.dtype
    )
    with torch.no_grad():
        linear.weight.copy_(weight)
        if bias is not None:
            linear.bias.copy_(bias)
    return linear


def copy_linears(linears: Iterable[nn.Module]) -> nn.ModuleList:
    """Copies of each ``nn.Linear`` of ``linears``."""
    return nn.ModuleList(copy_linear(linear.weight, linear.bias) for linear in linears)  # type: ignore[arg-type]


def copy_bilinear(weight: Tensor, bias: Tensor | None) -> nn.Bilinear:
    """An ``nn.Bilinear`` holding copies of ``weight`` ``(out, left, right)`` and ``bias``."""
    out, left, right = weight.shape
    bilinear = nn.Bilinear(left, right, out, bias=bias is not None, device=weight.device, dtype=weight.dtype)
    with torch.no_grad():
        bilinear.weight.copy_(weight)
        if bias is not None:
            bilinear.bias.copy_(bias)
    return bilinear


def apply_mlp(z: Tensor, linears: Iterable[nn.Module], activation: str | None) -> Tensor:
    """``linears`` in turn, the activation between them, as block.bootstrap's MLP."""
    for index, linear in enumerate(linears):
        z = linear(z if index == 0 else apply_activation(activation, z))
    return z


def chunk_parameters(weights: Sequence[Tensor], biases: Sequence[Tensor]) -> list[tuple[Tensor, Tensor]]:
    """Per-chunk ``(weight, bias)`` pairs from batched per-size groups, in chunk order."""
    return [(w, b) for group_w, group_b in zip(weights, biases) for w, b in zip(group_w, group_b)]
