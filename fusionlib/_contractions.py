r"""Full bilinear contractions that keep only their inputs for backward.

$z_{b,g,o} = \sum_{i,j} x_{b,g,i}\, W_{g,o,i,j}\, y_{b,g,j}$ costs one matrix multiply of
$b \cdot o \cdot i \cdot j$ multiply-adds, through the intermediate $P_{b,g,o,i} = \sum_j W_{g,o,i,j}\,
y_{b,g,j}$ — as large as the outer product $x \otimes y$ times $o / j$. Autograd would keep $P$ for
backward (``nn.Bilinear`` keeps worse); this function recomputes it instead, so training memory is the
inputs', and computes all four terms (forward, and the gradients of ``x``, ``y`` and ``W``) as matrix
multiplies. The batch is processed in tiles so that $P$ stays in cache.

Axis legend: ``b`` batch (flattened leading dims), ``g`` chunks, ``o`` outputs, ``i``/``j`` input features.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

TILE_BYTES = 1 << 21
"""Size of the intermediate of one batch tile (2 MiB: it stays in a core's L2 cache)."""


def batch_tiles(
    batch: int, per_row_elements: int, element_size: int, min_rows: int = 1
) -> list[tuple[int, int]]:
    """Row ranges covering the batch, each small enough for its intermediate to fit ``TILE_BYTES``.

    A tile has at least ``min_rows`` rows: every tile reads the whole weight, so tiles of fewer rows than
    the weight's contracted dim would move more weight than intermediate through memory. Under
    ``torch.compile`` and ``torch.export`` there is one tile, so a symbolic batch stays symbolic.
    """
    if torch.compiler.is_compiling():
        return [(0, batch)]
    rows = max(min_rows, TILE_BYTES // max(per_row_elements * element_size, 1))
    # An empty batch is one empty tile, so the results still have their shapes (and gradients).
    return [(start, min(start + rows, batch)) for start in range(0, max(batch, 1), rows)]


def chunk_tiles(inputs: Sequence[Tensor], count: int, features_per_chunk: int) -> list[tuple[int, int]]:
    """Ranges of ``count`` chunks whose expansions (``features_per_chunk`` per row and chunk, for the
    largest input's rows) fit ``TILE_BYTES`` together; one range under compilation."""
    if torch.compiler.is_compiling():
        return [(0, count)]  # the batch may be symbolic: no arithmetic on it
    rows = max(x.shape[:-1].numel() for x in inputs)
    return batch_tiles(count, rows * features_per_chunk, inputs[0].element_size())


def _project_right(y: Tensor, weight: Tensor) -> Tensor:
    """$P_{g,b,o,i} = \\sum_j W_{g,o,i,j} y_{b,g,j}$ as one batched GEMM: ``(g, b, o, i)``."""
    groups, out, left, right = weight.shape
    product = torch.matmul(y.transpose(0, 1), weight.reshape(groups, out * left, right).transpose(1, 2))
    return product.view(groups, y.shape[0], out, left)


class GroupedBilinear(torch.autograd.Function):
    """``x (b, g, i)``, ``y (b, g, j)``, ``weight (g, o, i, j)`` -> ``(b, g, o)``; saves x, y, weight only.

    The backward is written with differentiable operations, so double backward works too.
    """

    @staticmethod
    def forward(x: Tensor, y: Tensor, weight: Tensor) -> Tensor:
        groups, out, left, _ = weight.shape
        outputs = []
        for start, stop in batch_tiles(x.shape[0], groups * out * left, x.element_size(), weight.shape[3]):
            xs, ys = _rows(x, start, stop), _rows(y, start, stop)
            partial = _project_right(ys, weight)  # (g, t, o, i)
            tile = torch.matmul(partial, xs.transpose(0, 1).unsqueeze(-1)).squeeze(-1)
            outputs.append(tile.transpose(0, 1))
        return outputs[0] if len(outputs) == 1 else torch.cat(outputs)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple[Tensor, Tensor, Tensor], output: Tensor) -> None:
        ctx.save_for_backward(*inputs)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
        x, y, weight = ctx.saved_tensors
        # Under autocast the forward multiplied in bfloat16 and the saved tensors keep their own dtypes
        # (float32 weights, bfloat16 projections): the backward runs in their common, widest dtype, and
        # autograd casts each gradient back to its input's dtype.
        common = functools.reduce(torch.promote_types, (grad.dtype, x.dtype, y.dtype, weight.dtype))
        grad, x, y, weight = (t if t.dtype == common else t.to(common) for t in (grad, x, y, weight))
        groups, out, left, right = weight.shape
        need_x, need_y, need_w = ctx.needs_input_grad
        flat_weight = weight.reshape(groups, out * left, right)
        grads_x, grads_y = [], []
        grad_w = None
        for start, stop in batch_tiles(x.shape[0], groups * out * left, x.element_size(), weight.shape[3]):
            g = _rows(grad, start, stop).transpose(0, 1)  # (g, t, o)
            xs, ys = _rows(x, start, stop).transpose(0, 1), _rows(y, start, stop).transpose(0, 1)
            if need_x:
                partial = _project_right(_rows(y, start, stop), weight)  # recomputed, not stored
                grads_x.append(torch.matmul(g.unsqueeze(-2), partial).squeeze(-2).transpose(0, 1))
                del partial  # freed before the next intermediate of the same size is made
            if need_y or need_w:
                outer = (g.unsqueeze(-1) * xs.unsqueeze(-2)).reshape(groups, stop - start, out * left)
                if need_y:
                    grads_y.append(torch.matmul(outer, flat_weight).transpose(0, 1))
                if need_w:
                    if grad_w is None:
                        grad_w = torch.matmul(outer.transpose(1, 2), ys)
                    elif torch.is_grad_enabled():  # double backward: stay out of place
                        grad_w = torch.baddbmm(grad_w, outer.transpose(1, 2), ys)
                    else:  # accumulate without a second weight-sized tensor
                        grad_w.baddbmm_(outer.transpose(1, 2), ys)
                del outer
        grad_x = _joined(grads_x) if need_x else None
        grad_y = _joined(grads_y) if need_y else None
        return grad_x, grad_y, None if grad_w is None else grad_w.view_as(weight)


def _rows(x: Tensor, start: int, stop: int) -> Tensor:
    """Rows ``[start, stop)``; the tensor itself when that is all of it (one op fewer at small batch)."""
    return x if start == 0 and stop >= x.shape[0] else x[start:stop]


def _joined(tiles: list[Tensor]) -> Tensor:
    return tiles[0] if len(tiles) == 1 else torch.cat(tiles)


def grouped_bilinear_contraction(x: Tensor, y: Tensor, weight: Tensor) -> Tensor:
    """`GroupedBilinear` on inputs with any broadcastable leading dims ``(*, g, i)``, ``(*, g, j)``."""
    leading = torch.broadcast_shapes(x.shape[:-2], y.shape[:-2])
    groups, _, left, right = weight.shape
    x = x.expand(*leading, groups, left).reshape(-1, groups, left)
    y = y.expand(*leading, groups, right).reshape(-1, groups, right)
    if torch.is_grad_enabled() and (x.requires_grad or y.requires_grad or weight.requires_grad):
        out = GroupedBilinear.apply(x, y, weight)
    elif torch_bilinear_is_faster(x.shape[0], weight):
        out = torch.stack([F.bilinear(x[:, g], y[:, g], weight[g]) for g in range(groups)], dim=1)
    else:  # nothing to save for backward: skip the autograd.Function machinery
        out = GroupedBilinear.forward(x, y, weight)
    return out.reshape(*leading, groups, weight.shape[1])


def torch_bilinear_is_faster(rows: int, weight: Tensor) -> bool:
    """Whether torch's own bilinear kernel, one chunk at a time, beats `GroupedBilinear` in a forward
    without autograd: for cores of 80 features or more once a chunk's intermediate outgrows
    ``TILE_BYTES`` (measured on one core: 1.2x for a 256³ core from 16 rows, 1.9x for 20 cores of 80³ at
    256 rows; smaller cores stay faster batched). FlopCounterMode cannot count that kernel, so the FLOP
    tests count the autograd path, which is all matrix multiplies. One path under compilation, where
    the batch may be symbolic."""
    if torch.compiler.is_compiling():
        return False
    groups, out, left, right = weight.shape
    if weight.dtype in (torch.bfloat16, torch.float16) and groups > 1:
        # Measured: 20 cores of 80³ in bfloat16 at batch 512 took 1.7x the float32 time (batched: 0.24x).
        return False
    large_core = min(out, left, right) >= 80
    return large_core and rows * left * right * weight.element_size() >= TILE_BYTES
