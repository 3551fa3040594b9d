"""How joint training draws its batches: uniformly over the frames, balanced over the causes, or a mix.

The official code draws frames uniformly (with replacement): a rare cause then shows up in few batches,
and the class-weighted explanation loss gives its one frame the weight of some 30 background frames, so
the gradient a batch brings is mostly the luck of which rare frames it drew. A batch may instead draw a
share ``s`` of its samples balanced over the causes (the cause uniform, then a frame of that cause) and
the rest uniformly. A frame of cause ``c`` (a fraction ``f_c`` of the ``C`` causes' frames) is then
drawn with probability ``p_c = ((1 - s) + s / (C·f_c)) / N``, and each loss is weighted back to its own
target (`loss_weights`): the driving loss to the frames' frequencies, the explanation loss to the causes
equally, as the class weights ``1/f_c`` make it under uniform draws. The objectives stay those of the
official code; the weights' range shrinks from about 30 to about 5. ``s = 0`` is the official sampler.
Batches are drawn from ``(seed, step)``, so a resumed run draws those of the uninterrupted one.
"""

from __future__ import annotations

import numpy as np


def draw_batch(
    seed: int, step: int, size: int, causes: np.ndarray, balanced_share: float = 0.0
) -> np.ndarray:
    """``size`` frame indices, with replacement: ``size - round(size·s)`` uniform over the frames, then
    ``round(size·s)`` balanced over the causes present in ``causes`` (one per frame)."""
    rng = np.random.default_rng([seed, step])
    balanced = round(size * balanced_share)
    uniform = rng.integers(len(causes), size=size - balanced)
    if balanced == 0:
        return uniform
    order = np.argsort(causes, kind="stable")
    present, starts, counts = np.unique(causes[order], return_index=True, return_counts=True)
    chosen = rng.integers(len(present), size=balanced)
    offsets = np.floor(rng.random(balanced) * counts[chosen]).astype(np.int64)
    return np.concatenate([uniform, order[starts[chosen] + offsets]])


def loss_weights(frequencies: np.ndarray, balanced_share: float) -> tuple[np.ndarray, np.ndarray]:
    """Per cause, the weights that bring losses over batches drawn with ``balanced_share`` back to their
    targets: ``(driving, explanation)`` with ``driving_c = 1 / (N·p_c)`` (the frames' frequencies) and
    ``explanation_c = driving_c / (C·f_c)`` (every cause alike); a cause with no frame weighs 0.

    Used as weighted means (``Σ w_i L_i / Σ w_i``), so only their ratios matter: with ``s = 0`` they
    are 1 and the class weights ``1/f_c`` up to a constant factor.
    """
    frequencies = np.asarray(frequencies, dtype=np.float64)
    present = frequencies > 0
    causes = np.count_nonzero(present)
    balanced_rate = np.divide(1.0, causes * frequencies, out=np.zeros_like(frequencies), where=present)
    drawn = (1.0 - balanced_share) + balanced_share * balanced_rate  # N·p_c
    driving = np.divide(1.0, drawn, out=np.zeros_like(frequencies), where=present)
    return driving, driving * balanced_rate
