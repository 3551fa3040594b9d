"""The reference formulations, written the way block.bootstrap.pytorch writes them, for side-by-side timing.

Each class copies the weights of a fusionlib fusion into the layout the reference uses (separate
``nn.Linear`` modules per chunk, ``nn.Bilinear`` for full cores, a Python loop over chunks), so that
both compute the same function and ``--compare-naive`` can check the outputs before timing them.
Inputs are ``(batch, d_i)``, as in the reference.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import fusions


def reference_power_normalize(z: Tensor) -> Tensor:
    """The reference's signed square root and L2 normalisation."""
    z = torch.sqrt(F.relu(z)) - torch.sqrt(F.relu(-z))
    return F.normalize(z, p=2)


def copy_linear(weight: Tensor, bias: Tensor | None) -> nn.Linear:
    linear = nn.Linear(
        weight.shape[1], weight.shape[0], bias=bias is not None, device=weight.device, dtype=weight.dtype
    )
    with torch.no_grad():
        linear.weight.copy_(weight)
        if bias is not None:
            linear.bias.copy_(bias)
    return linear


def copy_modules(linears: Any) -> nn.ModuleList:
    return nn.ModuleList(copy_linear(linear.weight, linear.bias) for linear in linears)


def chunk_parameters(weights: Any, biases: Any) -> list[tuple[Tensor, Tensor]]:
    """Per-chunk (weight, bias) pairs from the batched per-size groups, in chunk order."""
    return [(w, b) for group_w, group_b in zip(weights, biases) for w, b in zip(group_w, group_b)]


def copy_bilinear(weight: Tensor, bias: Tensor | None) -> nn.Bilinear:
    out, left, right = weight.shape
    bilinear = nn.Bilinear(left, right, out, bias=bias is not None, device=weight.device, dtype=weight.dtype)
    with torch.no_grad():
        bilinear.weight.copy_(weight)
        if bias is not None:
            bilinear.bias.copy_(bias)
    return bilinear


class ReferenceChunked(nn.Module):
    """Block and BlockTucker as the reference computes them: one Python iteration per chunk."""

    def __init__(self, fusion: fusions.Block | fusions.BlockTucker) -> None:
        super().__init__()
        self.fusion_name = type(fusion).__name__
        self.sizes = list(fusion.chunk_sizes)
        self.normalize, self.pos_norm = fusion.normalize, fusion.pos_norm
        self.projections = copy_modules(fusion.projections.linears)
        self.shared = fusion.shared
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        if isinstance(fusion, fusions.Block):
            self.rank = fusion.rank
            self.merges: Any = nn.ModuleList(
                nn.ModuleList(copy_linear(w.T, b) for w, b in chunk_parameters(merge.weights, merge.biases))
                for merge in fusion.merges
            )
        else:
            self.rank = 0
            cores = chunk_parameters(fusion.cores.weights, fusion.cores.biases)
            self.cores = nn.ModuleList(copy_bilinear(w, b) for w, b in cores)

    def forward(self, *inputs: Tensor) -> Tensor:
        projections = [self.projections[0]] * len(inputs) if self.shared else list(self.projections)
        projected = [projection(x) for projection, x in zip(projections, inputs)]
        batch = projected[0].shape[0]
        chunked = [torch.split(x, self.sizes, dim=1) for x in projected]
        zs = []
        for index in range(len(self.sizes)):
            if self.rank:
                merges = [self.merges[0]] * len(inputs) if self.shared else list(self.merges)
                m = merges[0][index](chunked[0][index])
                for merge, chunks in zip(merges[1:], chunked[1:]):
                    m = m * merge[index](chunks[index])
                z = torch.sum(m.view(batch, self.rank, -1), 1)
            else:
                z = self.cores[index](chunked[0][index], chunked[1][index])
            if self.normalize and self.pos_norm == "before_cat":
                z = reference_power_normalize(z)
            zs.append(z)
        z = torch.cat(zs, 1)
        if self.normalize and self.pos_norm == "after_cat":
            z = reference_power_normalize(z)
        return self.linear_out(z)


class ReferenceProjected(nn.Module):
    """Mutan (one merge GEMM per input, rank as a view) and Tucker (``nn.Bilinear`` core)."""

    def __init__(self, fusion: fusions.Mutan | fusions.Tucker) -> None:
        super().__init__()
        self.normalize, self.shared = fusion.normalize, fusion.shared
        self.projections = copy_modules(fusion.projections.linears)
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        if isinstance(fusion, fusions.Mutan):
            self.rank = fusion.rank
            self.merges = copy_modules(fusion.merges)
        else:
            self.rank = 0
            self.core = copy_bilinear(fusion.core, fusion.core_bias)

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


class ReferenceBilinear(nn.Module):
    """The full bilinear fusion through ``nn.Bilinear`` (BEEF's code)."""

    def __init__(self, fusion: fusions.Bilinear) -> None:
        super().__init__()
        self.bilinear = copy_bilinear(fusion.weight, fusion.bias_vector)
        self.activation = fusion.output_activation

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        return self.activation(self.bilinear(x, y))


class ReferenceFactorized(nn.Module):
    """MLB, LinearSum, MFB and MFH: projections, activation, product (or sum), pooling, output layer."""

    def __init__(self, fusion: fusions.MLB | fusions.LinearSum | fusions.MFB | fusions.MFH) -> None:
        super().__init__()
        self.normalize = fusion.normalize
        self.input_activation, self.output_activation = fusion.input_activation, fusion.output_activation
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        self.factor = getattr(fusion, "factor", 1)
        self.summed = isinstance(fusion, fusions.LinearSum)
        if isinstance(fusion, fusions.MFB | fusions.MFH):
            self.stages: Any = nn.ModuleList(copy_modules(stage.linears) for stage in fusion.stages)
        else:
            self.stages = nn.ModuleList([copy_modules(fusion.projections.linears)])

    def forward(self, *inputs: Tensor) -> Tensor:
        pooled, previous = [], None
        for stage in self.stages:
            factors = [self.input_activation(linear(x)) for linear, x in zip(stage, inputs)]
            m = factors[0]
            for factor in factors[1:]:
                m = m + factor if self.summed else m * factor
            if previous is not None:
                m = m * previous
            previous = m
            z = torch.sum(m.view(m.shape[0], -1, self.factor), 2) if self.factor > 1 else m
            pooled.append(reference_power_normalize(z) if self.normalize else z)
        return self.output_activation(self.linear_out(torch.cat(pooled, 1)))


class ReferenceConcatMLP(nn.Module):
    def __init__(self, fusion: fusions.ConcatMLP) -> None:
        super().__init__()
        self.linears = copy_modules(fusion.linears)
        self.activation = fusion.hidden_activation

    def forward(self, *inputs: Tensor) -> Tensor:
        z = torch.cat(inputs, 1)
        for index, linear in enumerate(self.linears):
            z = linear(z if index == 0 else self.activation(z))
        return z


class ReferenceMCB(nn.Module):
    """MCB with dense count-sketch matrices (as compact bilinear pooling packages do) and real FFTs."""

    def __init__(self, fusion: fusions.MCB) -> None:
        super().__init__()
        self.normalize = fusion.normalize
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        self.output_activation = fusion.output_activation
        weight = fusion.linear_out.weight
        for index, (hashes, signs) in enumerate(fusion.sketches):
            matrix = torch.zeros(len(hashes), fusion.mm_dim, device=weight.device, dtype=weight.dtype)
            matrix[torch.arange(len(hashes)), hashes] = signs.to(weight.dtype)
            self.register_buffer(f"sketch_{index}", matrix)
        self.count = len(fusion.sketches)

    def forward(self, *inputs: Tensor) -> Tensor:
        # FFTs in float32 at least (CPU FFTs have no half-precision kernels).
        dtype = torch.promote_types(inputs[0].dtype, torch.float32)
        spectra = [
            torch.fft.rfft(x.to(dtype) @ getattr(self, f"sketch_{i}").to(dtype)) for i, x in enumerate(inputs)
        ]
        product = spectra[0]
        for spectrum in spectra[1:]:
            product = product * spectrum
        z = torch.fft.irfft(product, n=self.linear_out.in_features).to(inputs[0].dtype)
        if self.normalize:
            z = reference_power_normalize(z)
        return self.output_activation(self.linear_out(z))


REFERENCES: dict[type[nn.Module], Callable[[Any], nn.Module]] = {
    fusions.Block: ReferenceChunked,
    fusions.BlockTucker: ReferenceChunked,
    fusions.Mutan: ReferenceProjected,
    fusions.Tucker: ReferenceProjected,
    fusions.Bilinear: ReferenceBilinear,
    fusions.MLB: ReferenceFactorized,
    fusions.LinearSum: ReferenceFactorized,
    fusions.MFB: ReferenceFactorized,
    fusions.MFH: ReferenceFactorized,
    fusions.ConcatMLP: ReferenceConcatMLP,
    fusions.MCB: ReferenceMCB,
}


def reference_for(fusion: nn.Module) -> nn.Module | None:
    """The reference formulation of ``fusion`` with the same weights, or None for a fusion it lacks."""
    build = REFERENCES.get(type(fusion))
    return None if build is None else build(fusion).train(fusion.training)
