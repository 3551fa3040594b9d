"""The math of the fusions, as pure functions on tensors.

Axis legend used in the shapes below: ``*`` any leading (broadcast) dims, ``g`` chunks of one size,
``s`` chunk size, ``r`` rank, ``k`` pooling factor, ``m`` fused (``mm_dim``) features, ``o`` outputs.
Every function works on the last dimension(s) only, so any number of leading dims is accepted.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Sequence

import torch
from torch import Tensor

from ._contractions import chunk_tiles, grouped_bilinear_contraction
from ._sketches import circular_convolution, count_sketch

__all__ = [
    "bilinear",
    "block_terms",
    "chunk_sizes",
    "circular_convolution",
    "count_sketch",
    "factor_pool",
    "grouped_bilinear",
    "grouped_linear",
    "hadamard",
    "l2_normalize",
    "power_normalize",
    "rank_pool",
    "signed_sqrt",
    "size_groups",
    "split_last",
    "merge_last",
]

_LOW_PRECISION = (torch.float16, torch.bfloat16)


def _accumulation_dtype(dtype: torch.dtype) -> torch.dtype:
    """Reductions and square roots of half-precision tensors run in float32."""
    return torch.float32 if dtype in _LOW_PRECISION else dtype


def _widen(z: Tensor) -> Tensor:
    # A Python check is cheaper than a no-op `.to` dispatch, and these run on every forward.
    return z.float() if z.dtype in _LOW_PRECISION else z


def _cast(z: Tensor, dtype: torch.dtype) -> Tensor:
    return z if z.dtype == dtype else z.to(dtype)


def signed_sqrt(z: Tensor, eps: float = 1e-12) -> Tensor:
    r"""Signed square root $\operatorname{sign}(z)\sqrt{|z|}$ with a bounded gradient.

    Equal to $\operatorname{sign}(z)\sqrt{|z|}$ wherever $|z| \ge \varepsilon$ and linear,
    $z / \sqrt{\varepsilon}$, below, so the value is continuous and the gradient never exceeds
    $1/\sqrt{\varepsilon}$ (the plain form has an infinite gradient at 0 and ``sign * sqrt`` gives NaN).
    Computed in float32 for half-precision inputs.

    Shape: any; elementwise.
    """
    work = _widen(z)
    # z / sqrt(max(|z|, eps)) is sign(z) sqrt(|z|) above eps and z / sqrt(eps) below, in 4 kernels; the
    # clamp stops the gradient of the denominator below eps, so the gradient there is 1 / sqrt(eps).
    return _cast(work * work.abs().clamp_min(eps).rsqrt(), z.dtype)


def l2_normalize(z: Tensor, eps: float = 1e-12) -> Tensor:
    r"""$z / \max(\lVert z \rVert_2, \varepsilon)$ over the last dimension, in float32 for half precision.

    Scale-robust: where the squares of ``z`` overflow (float32 values beyond about $10^{19}$), the norm is
    taken of $z / \max_j |z_j|$ instead, so the result at any magnitude equals the result at a moderate
    one. Eager CPU calls check the plain norm first and take the scaled path only for the rows whose norm
    overflowed (the scaled one reads the tensor twice more), so each row is rounded as if it were alone;
    compiled, exported and accelerator code always takes
    the scaled path, which has no data-dependent branch and no host synchronisation.

    Shape: ``(*, d) -> (*, d)``.
    """
    work = _widen(z)
    if work.device.type == "cpu" and not torch.compiler.is_compiling():
        norm = torch.linalg.vector_norm(work, dim=-1, keepdim=True)
        # One number to read back: the sum of the norms is finite only if every norm is (1.5 us; 0.2 us
        # for a single row, against 5 us for isfinite().all()).
        total = norm.item() if norm.numel() == 1 else norm.sum().item()
        plain = work / norm.clamp_min(eps)
        if math.isfinite(total):
            return _cast(plain, z.dtype)
        # Only the rows whose norm overflowed take the scaled path: a NaN or a huge value in one row
        # must not change how the others are rounded.
        return _cast(torch.where(torch.isfinite(norm), plain, _scaled_l2_normalize(work, eps)), z.dtype)
    return _cast(_scaled_l2_normalize(work, eps), z.dtype)


def _scaled_l2_normalize(z: Tensor, eps: float) -> Tensor:
    # As LAPACK's nrm2 does: z / max(|z|, eps) = u / max(|u|, eps / s) for u = z / s, s = max_j |z_j|,
    # and no square of u exceeds 1.
    scale = z.abs().amax(dim=-1, keepdim=True).clamp_min(torch.finfo(z.dtype).tiny)
    unit = z / scale
    return unit / torch.maximum(torch.linalg.vector_norm(unit, dim=-1, keepdim=True), eps / scale)


def power_normalize(z: Tensor) -> Tensor:
    """Signed square root, then L2 normalisation over the last dimension (the papers' "SSQ + L2")."""
    return l2_normalize(signed_sqrt(z))


def hadamard(tensors: Sequence[Tensor]) -> Tensor:
    """Elementwise product of the tensors, broadcasting their shapes."""
    return functools.reduce(operator.mul, tensors)


def rank_pool(z: Tensor, rank: int) -> Tensor:
    r"""Sum the ``rank`` slices of the last dimension, rank being the slow index: $\sum_r z_{(r, d)}$.

    Shape: ``(*, r * d) -> (*, d)``.
    """
    # "... (r d) -> ... d" with a sum; a view and a native sum, as this runs on every forward (view, not
    # unflatten: the same view through a composite op, 1.2 us more per call; a 2-D input's view without
    # slicing its torch.Size, 0.8 us less).
    shape = z.shape
    if len(shape) == 2:
        parts = z.view(shape[0], rank, shape[1] // rank)
    else:
        parts = z.view(*shape[:-1], rank, shape[-1] // rank)
    if z.dtype not in _LOW_PRECISION:
        return parts.sum(-2)
    return parts.sum(-2, dtype=torch.float32).to(z.dtype)


def factor_pool(z: Tensor, factor: int) -> Tensor:
    r"""Sum-pool groups of ``factor`` consecutive features (MFB), the factor being the fast index.

    Shape: ``(*, d * k) -> (*, d)``.
    """
    # "... (d k) -> ... d" with a sum (view, as rank_pool).
    shape = z.shape
    if len(shape) == 2:
        parts = z.view(shape[0], shape[1] // factor, factor)
    else:
        parts = z.view(*shape[:-1], shape[-1] // factor, factor)
    if z.dtype not in _LOW_PRECISION:
        return parts.sum(-1)
    return parts.sum(-1, dtype=torch.float32).to(z.dtype)


def chunk_sizes(dim: int, chunks: int) -> tuple[int, ...]:
    """Split ``dim`` features into ``chunks`` contiguous chunks, as block.bootstrap.pytorch does.

    Every chunk has ``ceil(dim / chunks)`` features and the last one absorbs the remainder
    (256 in 5 chunks gives ``(52, 52, 52, 52, 48)``). Where that would leave the last chunk empty or
    negative (10 in 7 chunks), which the reference rejects, the split is balanced instead: sizes
    differ by at most one, larger chunks first.
    """
    if not 1 <= chunks <= dim:
        raise ValueError(f"chunk_sizes: chunks must be in [1, dim={dim}], got {chunks}")
    size = -(-dim // chunks)
    last = dim - size * (chunks - 1)
    if last >= 1:
        return (size,) * (chunks - 1) + (last,)
    base, extra = divmod(dim, chunks)
    return (base + 1,) * extra + (base,) * (chunks - extra)


def size_groups(sizes: Sequence[int]) -> tuple[tuple[int, int], ...]:
    """Runs of equal consecutive sizes as ``(count, size)`` pairs: ``(52, 52, 48) -> ((2, 52), (1, 48))``.

    Chunks of one size are computed in one batched contraction, so a split has at most two groups.
    """
    groups: list[list[int]] = []
    for size in sizes:
        if groups and groups[-1][1] == size:
            groups[-1][0] += 1
        else:
            groups.append([1, size])
    return tuple((count, size) for count, size in groups)


def grouped_linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    r"""One affine map per chunk, all chunks in one batched contraction: $y_g = W_g x_g + b_g$.

    Runs as one ``baddbmm`` with the chunk as the batch dimension; the result is a chunk-major tensor
    seen through a transposed view, which the elementwise ops that follow read as it is.

    Shape: ``x (*, g, i)``, ``weight (g, i, o)`` (input-major), ``bias (g, o)`` -> ``(*, g, o)``.
    """
    leading, (groups, features) = x.shape[:-2], x.shape[-2:]
    rows = x.reshape(-1, groups, features).transpose(0, 1)  # (g, b, i)
    out = torch.bmm(rows, weight) if bias is None else torch.baddbmm(bias.unsqueeze(1), rows, weight)
    return out.transpose(0, 1).reshape(*leading, groups, -1)


def block_terms(
    inputs: Sequence[Tensor],
    weights: Sequence[Sequence[Tensor]],
    biases: Sequence[Sequence[Tensor]],
    groups: Sequence[tuple[int, int]],
    rank: int,
) -> list[Tensor]:
    r"""BLOCK's chunk products: $z_c = \sum_r \prod_i (A^{(i)}_{c,r} x_{i,c} + a^{(i)}_{c,r})$.

    One ``baddbmm`` per input and chunk size (the chunks are its batch), one product per input and one
    rank sum per chunk size: a fixed handful of kernels however many chunks there are. Rank is the slow
    index of each expansion, as in the reference. At large batch the chunks of a size run a few at a
    time (``_contractions.chunk_tiles``), so that their expansions stay in cache.

    Shape: ``inputs[i] (*_i, sum of sizes)`` with broadcastable leading dims; ``weights[i][g]
    (count_g, size_g, rank * size_g)`` (input-major), ``biases[i][g] (count_g, rank * size_g)`` -> per
    group ``(*, count_g, size_g)``.
    """
    # At large batch the expansions of all chunks leave the cache: a few chunks at a time.
    tiles = [chunk_tiles(inputs, count, rank * size) for count, size in groups]
    widths = [(stop - first) * size for (_, size), ranges in zip(groups, tiles) for first, stop in ranges]
    # One split per input and parameter, whose backward is one concatenation: slicing each piece would
    # give each its own zero-filled, input-sized gradient to accumulate.
    pieces = [iter(_split(x, widths, -1)) for x in inputs]
    # The chunk axis leads inside, so each input's leading dims are padded to a common rank to broadcast.
    depth = max(x.dim() for x in inputs) - 1
    out = []
    for index, ((_, size), ranges) in enumerate(zip(groups, tiles)):
        counts = [stop - first for first, stop in ranges]
        tiled_weights = [iter(_split(weight[index], counts, 0)) for weight in weights]
        tiled_biases = [iter(_split(bias[index], counts, 0)) for bias in biases]
        pooled = []
        for _ in ranges:
            factors = [
                _expanded_chunks(next(piece), next(weight), next(bias), size, depth)
                for piece, weight, bias in zip(pieces, tiled_weights, tiled_biases)
            ]
            pooled.append(rank_pool(hadamard(factors), rank))  # (g, *, s)
        out.append((pooled[0] if len(pooled) == 1 else torch.cat(pooled)).movedim(0, -2))
    return out


def _split(x: Tensor, sizes: Sequence[int], dim: int) -> Sequence[Tensor]:
    """``torch.split``, skipped for a single piece (one op fewer on the hot path)."""
    return (x,) if len(sizes) == 1 else torch.split(x, list(sizes), dim)


def _expanded_chunks(x: Tensor, weight: Tensor, bias: Tensor, size: int, depth: int) -> Tensor:
    """``x (*, g * s)``: its ``g`` chunks, each through its own affine map, as ``(g, *, r * s)``."""
    taken = weight.shape[0]
    chunks = x.reshape(-1, taken, size).transpose(0, 1)
    expanded = torch.baddbmm(bias.unsqueeze(1), chunks, weight)  # (g, rows, r * s)
    leading = (1,) * (depth - x.dim() + 1) + tuple(x.shape[:-1])
    return expanded if len(leading) == 1 else expanded.reshape(taken, *leading, weight.shape[-1])


def bilinear(x: Tensor, y: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    r"""Full bilinear map $z_o = x^\top W_o y + b_o$, broadcasting the leading dims of ``x`` and ``y``.

    Unlike ``torch.nn.functional.bilinear`` the leading dims broadcast. The larger input is contracted
    first, so the intermediate is ``(*, o, min(i, j))`` and no outer product is formed.

    Shape: ``x (*, i)``, ``y (*, j)``, ``weight (o, i, j)``, ``bias (o,)`` -> ``(*, o)``.
    """
    out = grouped_bilinear(x.unsqueeze(-2), y.unsqueeze(-2), weight.unsqueeze(0)).squeeze(-2)
    return out if bias is None else out + bias


def grouped_bilinear(x: Tensor, y: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    r"""One full bilinear core per chunk: $z_{g,o} = x_g^\top W_{g,o}\, y_g + b_{g,o}$.

    ``y`` is contracted first, with the weight as it is stored (contracting ``x`` first would copy the
    whole weight on every call to transpose it); the intermediate is tiled over the batch and recomputed
    in backward rather than stored, so training keeps only the inputs (see `fusionlib._contractions`).

    Shape: ``x (*, g, i)``, ``y (*, g, j)``, ``weight (g, o, i, j)``, ``bias (g, o)`` -> ``(*, g, o)``.
    """
    out = grouped_bilinear_contraction(x, y, weight)
    return out if bias is None else out + bias


def split_last(x: Tensor, groups: Sequence[tuple[int, int]]) -> list[Tensor]:
    """Split the last dim into the chunk groups of `size_groups`, each viewed ``(*, g, s)``."""
    widths = [count * size for count, size in groups]
    parts = _split(x, widths, -1)
    # "... (g s) -> ... g s" for each part.
    return [part.unflatten(-1, (count, size)) for part, (count, size) in zip(parts, groups)]


def merge_last(parts: Sequence[Tensor]) -> Tensor:
    """Inverse of `split_last`: flatten each ``(*, g, s)`` and concatenate on the last dim."""
    flat = [part.flatten(-2) for part in parts]  # "... g s -> ... (g s)"
    return flat[0] if len(flat) == 1 else torch.cat(flat, dim=-1)
