"""Does the explainer look at the cause? Its attention over a feature map against the cause object's box.

An attention map ``(h, w)`` weighs the cells of a layer's map. The backbone's stride-2 convolutions are
centred (padding ``k // 2``), so in a map ``s`` times smaller than the ``H x W`` frame, cell ``(i, j)`` is
centred on pixel ``(s·i, s·j)`` (`cell_stride`); it is taken to see the pixels nearer its centre than any
other cell's (`cell_edges`); the stem's max-pool (``BackboneSpec.stem_pool``) is centred as well. Its
receptive field is far wider (at the ``tiny`` preset's layer 3, 51 pixels of the 64; at the ``main``
preset's, whose stem pools, 99: the whole frame): this is the part of the frame it is centred on. The
box is the one the world records for the frame's cause (`.world.simulate.Drive.cause_boxes`).

- ``mass``: the attention inside the box, ``Σ_ij a_ij · |cell_ij ∩ box| / |cell_ij|`` (each cell's
  weight spread evenly over its pixels);
- ``share``: the same for a uniform attention (``1 / hw`` on every cell): what looking anywhere scores;
- ``hit``: whether the most attended cell overlaps the box (the pointing game), against ``chance``, the
  fraction of cells that overlap it;
- ``average_mass`` and ``average_hit``: the same two for the explainer's attention averaged over all the
  frames, the one map that ignores the frame: an attention that follows the scene beats it, one that
  only learned where causes tend to be does not.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..world.labels import CAUSES

__all__ = ["attention_in_boxes", "cell_edges", "cell_overlaps", "cell_stride", "summarize_boxes"]


def cell_stride(grid: tuple[int, int], image: tuple[int, int]) -> int:
    """The stride ``s`` of a ``grid = (h, w)`` map over an ``image = (H, W)``: the power of 2 with
    ``ceil(H / s) = h`` and ``ceil(W / s) = w`` (each stride-2 stage of the backbone rounds up)."""
    (h, w), (height, width) = grid, image
    stride = 1
    while -(-height // stride) > h or -(-width // stride) > w:
        stride *= 2
    if (-(-height // stride), -(-width // stride)) != (h, w):
        raise ValueError(f"a {h}x{w} map is not a stride-2^k map of a {height}x{width} image")
    return stride


def cell_edges(cells: int, size: int, stride: int) -> np.ndarray:
    """The ``cells + 1`` edges of the cells along one axis, in pixels (pixel ``p`` spans ``[p, p + 1)``):
    cell ``k`` is centred on pixel ``stride·k`` and owns the pixels nearer its centre than another's."""
    centres = stride * np.arange(cells) + 0.5
    return np.concatenate([[0.0], (centres[1:] + centres[:-1]) / 2, [float(size)]])


def cell_overlaps(boxes: np.ndarray, grid: tuple[int, int], image: tuple[int, int]) -> np.ndarray:
    """The fraction of each cell inside each box: ``(n, 4)`` boxes ``(top, bottom, left, right)`` in
    pixels -> ``(n, h, w)`` in [0, 1], for a ``grid = (h, w)`` map over an ``image = (H, W)``."""
    (h, w), (height, width) = grid, image
    stride = cell_stride(grid, image)
    row_edges, col_edges = cell_edges(h, height, stride), cell_edges(w, width, stride)
    top, bottom, left, right = (boxes[:, k, None] for k in range(4))
    rows = np.clip(np.minimum(bottom, row_edges[1:]) - np.maximum(top, row_edges[:-1]), 0.0, None)
    cols = np.clip(np.minimum(right, col_edges[1:]) - np.maximum(left, col_edges[:-1]), 0.0, None)
    return (rows / np.diff(row_edges))[:, :, None] * (cols / np.diff(col_edges))[:, None, :]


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
    (``"all"``) and for each cause with such frames: ``{"frames", "mass", "share", "hit", "chance",
    "average_mass", "average_hit"}`` (all but the first as percentages); the average map is that of
    all of ``weights (n, h, w)``'s frames."""
    in_view = (causes > 0) & np.isfinite(boxes).all(-1)
    measured = attention_in_boxes(weights[in_view], boxes[in_view], image)
    average_map = np.broadcast_to(weights.mean(0), weights[in_view].shape)
    average = attention_in_boxes(average_map, boxes[in_view], image)
    measured.update(average_mass=average["mass"], average_hit=average["hit"])
    groups = {"all": np.ones(int(in_view.sum()), bool)}
    for cause in range(1, len(CAUSES)):
        groups[CAUSES[cause]] = causes[in_view] == cause
    summary: dict[str, dict[str, Any]] = {}
    for name, chosen in groups.items():
        if chosen.any():
            means = {key: 100.0 * float(value[chosen].mean()) for key, value in measured.items()}
            summary[name] = {"frames": int(chosen.sum()), **means}
    return summary
