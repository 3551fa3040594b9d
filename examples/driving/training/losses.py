"""Training objectives, as the official code computes them."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..world.labels import CAUSES

OUTLIER_METRES = 100.0


def trajectory_loss(
    predicted: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean Euclidean distance over the 13 points (the code's "MSE" is not squared), over the samples;
    with ``weights`` (``(b,)``), their weighted mean ``Σ w_i d_i / Σ w_i``.

    Samples whose mean distance reaches 100 m are left out, as the official code does for GPS errors.

    Shape: ``(b, 13, 2)`` both; returns a scalar.
    """
    distance = torch.linalg.vector_norm(predicted - target, dim=-1)
    per_sample = distance.mean(dim=-1)
    kept = per_sample < OUTLIER_METRES
    if not bool(kept.any()):
        return distance.sum() * 0.0
    if weights is None:
        return distance[kept].mean()
    return (per_sample[kept] * weights[kept]).sum() / weights[kept].sum()


def class_weights(frequencies: np.ndarray) -> torch.Tensor:
    """$w_c = 1 / \\mathrm{freq}_c$ over the training frames (the official ``use_class_weights``)."""
    frequencies = np.asarray(frequencies, dtype=np.float64)
    missing = [CAUSES[c] for c in np.flatnonzero(frequencies <= 0)]
    if missing:
        raise ValueError(f"class weights: no training frame of {missing}; generate more training drives")
    return torch.from_numpy(1.0 / frequencies).float()


def explanation_loss(logits: torch.Tensor, causes: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Class-weighted cross-entropy (weighted mean, divided by the sum of the targets' weights)."""
    return F.cross_entropy(logits, causes, weight=weights)
