r"""What the fusions that weight their inputs share (GMU, AttentionSum, Deepset): a linear map of the
concatenated inputs that never expands them, a weighted sum that never stacks them, and a softmax over the
present inputs only.

Axis legend: ``*`` broadcast leading dims, ``n`` inputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ..layers import linear_call

__all__ = ["concatenated_linear", "present_softmax", "weighted_sum"]


def concatenated_linear(inputs: Sequence[Tensor], linear: nn.Linear) -> Tensor:
    r"""$W [x_1; \dots; x_n] + b$.

    Inputs of one leading shape are concatenated for one matrix multiply; with different leading shapes
    each is multiplied by its slice of the weight and the results broadcast when summed, so that none is
    expanded. Shape: ``inputs[i] (*_i, d_i)`` -> ``(*, out_features)``.
    """
    leading = inputs[0].shape[:-1]
    if all(x.shape[:-1] == leading for x in inputs[1:]):
        return linear_call(linear, torch.cat(list(inputs), dim=-1))
    slices = torch.split(linear.weight, [x.shape[-1] for x in inputs], dim=1)
    partial = [torch.nn.functional.linear(x, w) for x, w in zip(inputs, slices)]
    total = sum(partial[1:], partial[0])
    return total if linear.bias is None else total + linear.bias


def weighted_sum(hidden: Sequence[Tensor], weights: Tensor) -> Tensor:
    r"""$\sum_i w_i \odot h_i$ without stacking the ``h_i`` (their leading dims may differ).

    Shape: ``hidden[i] (*_i, o)``, ``weights (*, n, o)`` or ``(*, n, 1)`` -> ``(*, o)``.
    """
    mixed = [weights.select(-2, index) * h for index, h in enumerate(hidden)]
    return sum(mixed[1:], mixed[0])


def present_softmax(scores: Tensor, present: Tensor, dim: int) -> Tensor:
    r"""$\mathrm{softmax}$ over the present entries of ``dim``: $w_i = m_i e^{s_i} / \sum_j m_j e^{s_j}$, and 0
    everywhere along ``dim`` where nothing is present.

    Computed in float32 at least (float16 and bfloat16 scores are widened, the weights cast back). Absent
    entries get the most negative finite number, not -inf: a row with nothing present then has finite
    (uniform) weights and gradients before it is zeroed, and an absent score (NaN included) is never read.
    Shape: ``scores`` and ``present`` (bool) broadcastable -> their broadcast shape.
    """
    work = torch.promote_types(scores.dtype, torch.float32)
    masked = torch.where(present, scores.to(work), torch.finfo(work).min)
    weights = torch.softmax(masked, dim=dim) * present.any(dim=dim, keepdim=True)
    return weights.to(scores.dtype)
