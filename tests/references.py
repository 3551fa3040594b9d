"""Float64 references written from the papers' equations, independent of fusionlib's forward code.

The bilinear family is checked through the dense tensor its parameters define: affine maps are made
linear by appending a constant 1 to each vector (``augment``), so a fusion of ``n`` inputs is the tensor
``T`` with ``y = T x_1 ... x_n`` (the mode products of BEEF's Eq. 1) on the augmented inputs.
"""

from __future__ import annotations

import string

import torch
from torch import Tensor

LETTERS = "pqtuvw"  # the modes of the inputs in the einsum strings below


def augment(x: Tensor) -> Tensor:
    """``(*, d) -> (*, d + 1)`` with a trailing 1."""
    return torch.cat([x, torch.ones(*x.shape[:-1], 1, dtype=x.dtype)], dim=-1)


def affine_matrix(weight: Tensor, bias: Tensor) -> Tensor:
    """``[[W, b], [0, 1]]``: the affine map ``Wx + b`` acting on augmented vectors."""
    top = torch.cat([weight, bias[:, None]], dim=1)
    bottom = torch.zeros(1, weight.shape[1] + 1, dtype=weight.dtype)
    bottom[0, -1] = 1
    return torch.cat([top, bottom], dim=0)


def linear_rows(weight: Tensor, bias: Tensor) -> Tensor:
    """``[W, b]``: the rows of an affine map on augmented vectors (no constant row)."""
    return torch.cat([weight, bias[:, None]], dim=1)


def apply_tensor(tensor: Tensor, inputs: list[Tensor]) -> Tensor:
    """``T x_1 ... x_n``: contract every mode but the first with the (augmented) inputs, broadcasting."""
    modes = LETTERS[: len(inputs)]
    spec = "o" + modes + "," + ",".join("..." + m for m in modes) + "->...o"
    return torch.einsum(spec, tensor, *inputs)


def rank_core(factors: list[Tensor], rank: int) -> Tensor:
    """The CP core ``D[j, a_1..a_n] = sum_r prod_i F_i[r * s + j, a_i]`` (rank the slow index)."""
    reshaped = [f.reshape(rank, -1, f.shape[-1]) for f in factors]
    modes = LETTERS[: len(factors)]
    spec = ",".join("rj" + m for m in modes) + "->j" + modes
    return torch.einsum(spec, *reshaped)


def change_modes(core: Tensor, matrices: list[Tensor]) -> Tensor:
    """``core x_2 M_1 x_3 M_2 ...``: map every input mode of ``core`` through a matrix."""
    modes = LETTERS[: len(matrices)]
    targets = string.ascii_uppercase[: len(matrices)]
    spec = "o" + modes + "," + ",".join(m + t for m, t in zip(modes, targets)) + "->o" + targets
    return torch.einsum(spec, core, *matrices)


def signed_sqrt_l2(z: Tensor) -> Tensor:
    """The papers' power normalisation, written plainly: sign(z) sqrt|z|, then unit L2 norm on the last dim."""
    root = torch.sign(z) * torch.sqrt(torch.abs(z))
    return root / torch.sqrt((root**2).sum(-1, keepdim=True)).clamp_min(1e-12)
