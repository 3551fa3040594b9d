"""Does the explainer look at the cause? Its attention over a feature map against the cause object's box.

An attention map ``(h, w)`` weighs the cells of a layer's map; cell ``(i, j)`` is taken to see the
image rectangle ``rows [i·H/h, (i+1)·H/h) × cols [j·W/w, (j+1)·W/w)`` of the ``H × W`` frame (its
receptive field is wider; this is the part of the frame it is centred on). The box is the one the world
records for the frame's cause (`.world.simulate.Drive.cause_boxes`).

- ``mass``: the attention inside the box, ``Σ_ij a_ij · |cell_ij ∩ box| / |cell_ij|`` (each cell's
  weight spread evenly over its rectangle);
- ``share``: the same for a uniform attention, ``|box| / |frame|``: what looking anywhere scores;
- ``hit``: whether the most attended cell overlaps the box (the pointing game), against ``chance``, the
  fraction of cells that overlap it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..world.labels import CAUSES

__all__ = ["attention_in_boxes", "cell_overlaps", "summarize_boxes"]


def cell_overlaps(boxes: np.ndarray, grid: tuple[int, int], image: tuple[int, int]) -> np.ndarray:
    """The fraction of each cell's rectangle inside each box: ``(n, 4)`` boxes ``(top, bottom, left,
    right)`` in pixels -> ``(n, h, w)`` in [0, 1], for a ``grid = (h, w)`` over an ``image = (H, W)``."""
    (h, w), (height, width) = grid, image
    row_edges, col_edges = np.linspace(0.0, height, h + 1), np.linspace(0.0, width, w + 1)
    top, bottom, left, right = (boxes[:, k, None] for k in range(4))
    rows = np.clip(np.minimum(bottom, row_edges[1:]) - np.maximum(top, row_edges[:-1]), 0.0, None)
    cols = np.clip(np.minimum(right, col_edges[1:]) - np.maximum(left, col_edges[:-1]), 0.0, None)
    return (rows / (height / h))[:, :, None] * (cols / (width / w))[:, None, :]


def attention_in_boxes(
    weights: np.ndarray, boxes: np.ndarray, image: tuple[int, int]
) -> dict[str, np.ndarray]:
    """Per frame: ``mass``, ``share``, ``hit`` and ``chance`` (module docstring) of ``weights (n, h, w)``
    (each summing to 1) against ``boxes (n, 4)``."""
    n, h, w = weights.shape
    overlaps = cell_overlaps(boxes, (h, w), image)
    top_cell = weights.reshape(n, -1).argmax(-1)
    return {
        "mass": (weights * overlaps).sum((1, 2)),
        "share": overlaps.mean((1, 2)),
        "hit": overlaps.reshape(n, -1)[np.arange(n), top_cell] > 0,
        "chance": (overlaps > 0).mean((1, 2)),
    }


def summarize_boxes(
    weights: np.ndarray, boxes: np.ndarray, causes: np.ndarray, image: tuple[int, int]
) -> dict[str, dict[str, Any]]:
    """`attention_in_boxes` averaged over the frames whose cause is in view, for all causes together
    (``"all"``) and for each cause with such frames: ``{"frames", "mass", "share", "hit", "chance"}`` (the
    last four as percentages)."""
    in_view = (causes > 0) & np.isfinite(boxes).all(-1)
    measured = attention_in_boxes(weights[in_view], boxes[in_view], image)
    groups = {"all": np.ones(int(in_view.sum()), bool)}
    for cause in range(1, len(CAUSES)):
        groups[CAUSES[cause]] = causes[in_view] == cause
    summary = {}
    for name, chosen in groups.items():
        if chosen.any():
            summary[name] = {"frames": int(chosen.sum())}
            summary[name].update({key: 100.0 * float(value[chosen].mean()) for key, value in measured.items()})
    return summary
