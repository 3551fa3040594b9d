"""Where the explainer looks: the attention's mass in the cause's box against a brute-force count."""

from __future__ import annotations

import numpy as np
import pytest

from examples.driving.evaluation.attention import (
    attention_in_boxes,
    cell_edges,
    cell_overlaps,
    cell_stride,
    summarize_boxes,
)

IMAGE = (36, 64)
GRID = (5, 8)


STRIDE = 8  # 36 x 64 frames, layer 3: cell (i, j) is centred on pixel (8i, 8j)


def overlaps_by_counting(box: np.ndarray, grid=GRID, image=IMAGE, per_pixel: int = 40) -> np.ndarray:
    """The fraction of each cell inside the box, by counting the sub-pixels of a fine grid, each given
    to the cell whose centre (pixel ``(8i, 8j)``'s centre) is nearest."""
    (h, w), (height, width) = grid, image
    rows = (np.arange(height * per_pixel) + 0.5) / per_pixel
    cols = (np.arange(width * per_pixel) + 0.5) / per_pixel
    inside = ((rows >= box[0]) & (rows < box[1]))[:, None] & ((cols >= box[2]) & (cols < box[3]))[None, :]
    cell_rows = np.abs(rows[:, None] - (STRIDE * np.arange(h) + 0.5)).argmin(1)
    cell_cols = np.abs(cols[:, None] - (STRIDE * np.arange(w) + 0.5)).argmin(1)
    counts, sizes = np.zeros(grid), np.zeros(grid)
    index = (cell_rows[:, None].repeat(len(cols), 1), cell_cols[None, :].repeat(len(rows), 0))
    np.add.at(counts, index, inside)
    np.add.at(sizes, index, 1)
    return counts / sizes


def random_boxes(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    top, left = rng.uniform(0, 30, count), rng.uniform(0, 56, count)
    return np.stack(
        [
            top,
            np.minimum(top + rng.uniform(0.3, 12, count), 36),
            left,
            np.minimum(left + rng.uniform(0.3, 20, count), 64),
        ],
        -1,
    ).astype(np.float32)


def test_cell_overlaps_match_a_count_of_sub_pixels():
    boxes = random_boxes(6)
    computed = cell_overlaps(boxes, GRID, IMAGE)
    for box, overlap in zip(boxes, computed):
        # One sub-pixel is 1/40 of a pixel: the count is off by at most an edge's worth of them.
        np.testing.assert_allclose(overlap, overlaps_by_counting(box), atol=0.03)
    whole = cell_overlaps(np.array([[0, 36, 0, 64]], np.float32), GRID, IMAGE)
    np.testing.assert_allclose(whole, np.ones((1, *GRID)), rtol=1e-12)


def test_a_cell_is_centred_where_the_backbone_centres_it():
    assert cell_stride((5, 8), IMAGE) == 8  # layer 3
    assert cell_stride((9, 16), IMAGE) == 4  # layer 2
    assert cell_stride((3, 4), IMAGE) == 16  # layer 4
    with pytest.raises(ValueError, match="a 6x8 map is not a stride-2"):
        cell_stride((6, 8), IMAGE)
    # The edges lie halfway between the centres 8k + 0.5; the frame's border closes the outer cells.
    np.testing.assert_array_equal(cell_edges(5, 36, 8), [0, 4.5, 12.5, 20.5, 28.5, 36])
    # Where the backbone's layer 3 is centred: the middle of the input pixels one cell depends on.
    import torch

    from examples.driving.model.backbone import R2Plus1D
    from examples.driving.training.config import PRESETS

    torch.manual_seed(0)
    network = R2Plus1D(PRESETS["tiny"].backbone).eval().double()
    frames = torch.randn(1, 3, 5, *IMAGE, dtype=torch.float64, requires_grad=True)
    layer3 = network(frames)["layer3"]
    assert layer3.shape[-2:] == GRID
    (gradient,) = torch.autograd.grad(layer3[0, :, :, 2, 4].sum(), frames)
    _, cols = gradient.abs().sum((0, 1, 2)).nonzero().T
    assert cols.min() > 0  # not clipped by the frame on either side
    assert cols.max() < IMAGE[1] - 1
    assert (cols.min() + cols.max()) / 2 == 8 * 4
    assert cols.max() - cols.min() + 1 == 51  # its receptive field, as attention.py says
    # With the stem's pool (the main preset), layer 3 is a stride-16 map, centred as well; its receptive
    # field is wider than the 36x64 frame, so a larger frame shows where it is centred.
    pooled = R2Plus1D(PRESETS["main"].backbone).eval().double()
    assert PRESETS["main"].backbone.stem_pool
    assert pooled(frames)["layer3"].shape[-2:] == (3, 4)
    assert cell_stride((3, 4), IMAGE) == 16
    large = torch.randn(1, 3, 5, 40, 160, dtype=torch.float64, requires_grad=True)
    (gradient,) = torch.autograd.grad(pooled(large)["layer3"][0, :, :, 1, 4].sum(), large)
    _, cols = gradient.abs().sum((0, 1, 2)).nonzero().T
    assert cols.min() > 0
    assert cols.max() < 160 - 1
    assert (cols.min() + cols.max()) / 2 == 16 * 4
    assert cols.max() - cols.min() + 1 == 99


def test_mass_share_hit_and_chance():
    boxes = random_boxes(5, seed=1)
    rng = np.random.default_rng(2)
    weights = rng.random((5, *GRID))
    weights /= weights.sum((1, 2), keepdims=True)
    measured = attention_in_boxes(weights, boxes, IMAGE)
    for k, box in enumerate(boxes):
        overlap = overlaps_by_counting(box)
        assert measured["mass"][k] == pytest.approx((weights[k] * overlap).sum(), abs=0.02)
        assert measured["share"][k] == pytest.approx(overlap.mean(), abs=0.02)  # 1/40 on each cell
        top = np.unravel_index(weights[k].argmax(), GRID)
        assert measured["hit"][k] == (overlap[top] > 0)
        assert measured["chance"][k] == pytest.approx((overlap > 0).mean())
    # All the attention on one cell inside the box: mass = that cell's share inside, and a hit.
    peaked = np.zeros((1, *GRID))
    peaked[0, 2, 3] = 1.0
    box = np.array([[12.5, 20.5, 20.5, 28.5]])  # exactly cell (2, 3): the pixels nearest (16, 24)
    single = attention_in_boxes(peaked, box, IMAGE)
    assert single["mass"][0] == pytest.approx(1.0, rel=1e-6)
    assert single["hit"][0]
    assert single["chance"][0] == pytest.approx(1 / 40)


def test_summary_keeps_the_frames_whose_cause_is_in_view():
    boxes = random_boxes(4, seed=3)
    boxes[1] = np.nan  # its object out of view
    causes = np.array([1, 1, 0, 3])
    weights = np.full((4, *GRID), 1 / 40)
    summary = summarize_boxes(weights, boxes, causes, IMAGE)
    assert summary["all"]["frames"] == 2
    assert summary["congestion"]["frames"] == 1
    assert "stop sign" not in summary
    assert set(summary) == {"all", "congestion", "red light"}
    # A uniform attention scores the uniform share: the mean over the cells of their part in the box.
    shares = [overlaps_by_counting(b).mean() for b in boxes[[0, 3]]]
    assert summary["all"]["mass"] == pytest.approx(100 * np.mean(shares), abs=2.0)
    assert summary["all"]["mass"] == pytest.approx(summary["all"]["share"], rel=1e-5)


def test_the_average_map_is_the_attention_averaged_over_every_frame():
    boxes = random_boxes(3, seed=4)
    causes = np.array([2, 0, 5])  # the middle frame has no cause: in the average, not in the measures
    weights = np.zeros((3, *GRID))
    weights[0, 0, 0] = 1.0
    weights[1, 0, 0] = weights[1, 4, 7] = 0.5
    weights[2] = 1 / 40
    summary = summarize_boxes(weights, boxes, causes, IMAGE)
    average = sum(weights[k] for k in range(3)) / 3
    masses = [(average * overlaps_by_counting(boxes[k])).sum() for k in (0, 2)]
    assert summary["all"]["average_mass"] == pytest.approx(100 * np.mean(masses), abs=2.0)
    top = np.unravel_index(average.argmax(), GRID)
    hits = [cell_overlaps(boxes[k][None], GRID, IMAGE)[0][top] > 0 for k in (0, 2)]
    assert summary["all"]["average_hit"] == pytest.approx(100 * np.mean(hits))
    # A frame's own attention is not the average: on frame 0, all of it on cell (0, 0).
    own = cell_overlaps(boxes[:1], GRID, IMAGE)[0, 0, 0]
    assert summary["stop sign"]["mass"] == pytest.approx(100 * own, rel=1e-6)
