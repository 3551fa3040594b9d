"""Where the explainer looks: the attention's mass in the cause's box against a brute-force count."""

from __future__ import annotations

import numpy as np
import pytest

from examples.driving.evaluation.attention import attention_in_boxes, cell_overlaps, summarize_boxes

IMAGE = (36, 64)
GRID = (5, 8)


def overlaps_by_counting(box: np.ndarray, grid=GRID, image=IMAGE, per_pixel: int = 40) -> np.ndarray:
    """The fraction of each cell inside the box, by counting the centres of a fine grid of sub-pixels."""
    (h, w), (height, width) = grid, image
    rows = (np.arange(height * per_pixel) + 0.5) / per_pixel
    cols = (np.arange(width * per_pixel) + 0.5) / per_pixel
    inside = ((rows >= box[0]) & (rows < box[1]))[:, None] & ((cols >= box[2]) & (cols < box[3]))[None, :]
    cell_rows = np.minimum((rows * h / height).astype(int), h - 1)
    cell_cols = np.minimum((cols * w / width).astype(int), w - 1)
    counts = np.zeros(grid)
    np.add.at(counts, (cell_rows[:, None].repeat(len(cols), 1), cell_cols[None, :].repeat(len(rows), 0)), inside)
    return counts / (inside.size / (h * w))


def random_boxes(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    top, left = rng.uniform(0, 30, count), rng.uniform(0, 56, count)
    return np.stack(
        [top, np.minimum(top + rng.uniform(0.3, 12, count), 36), left, np.minimum(left + rng.uniform(0.3, 20, count), 64)],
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


def test_mass_share_hit_and_chance():
    boxes = random_boxes(5, seed=1)
    rng = np.random.default_rng(2)
    weights = rng.random((5, *GRID))
    weights /= weights.sum((1, 2), keepdims=True)
    measured = attention_in_boxes(weights, boxes, IMAGE)
    for k, box in enumerate(boxes):
        overlap = overlaps_by_counting(box)
        assert measured["mass"][k] == pytest.approx((weights[k] * overlap).sum(), abs=0.02)
        area = (box[1] - box[0]) * (box[3] - box[2]) / (IMAGE[0] * IMAGE[1])
        assert measured["share"][k] == pytest.approx(area, rel=1e-5)
        top = np.unravel_index(weights[k].argmax(), GRID)
        assert measured["hit"][k] == (cell_overlaps(box[None], GRID, IMAGE)[0][top] > 0)
        assert measured["chance"][k] == pytest.approx((overlap > 0).mean())
    # All the attention on one cell inside the box: mass = that cell's share inside, and a hit.
    peaked = np.zeros((1, *GRID))
    peaked[0, 2, 3] = 1.0
    box = np.array([[14.4, 21.6, 24.0, 32.0]])  # exactly cell (2, 3)
    single = attention_in_boxes(peaked, box, IMAGE)
    assert single["mass"][0] == pytest.approx(1.0, rel=1e-6)
    assert single["hit"][0] and single["chance"][0] == pytest.approx(1 / 40)


def test_summary_keeps_the_frames_whose_cause_is_in_view():
    boxes = random_boxes(4, seed=3)
    boxes[1] = np.nan  # its object out of view
    causes = np.array([1, 1, 0, 3])
    weights = np.full((4, *GRID), 1 / 40)
    summary = summarize_boxes(weights, boxes, causes, IMAGE)
    assert summary["all"]["frames"] == 2 and summary["congestion"]["frames"] == 1
    assert "stop sign" not in summary and set(summary) == {"all", "congestion", "red light"}
    # A uniform attention puts the box's share of the frame in it.
    shares = [(b[1] - b[0]) * (b[3] - b[2]) / (36 * 64) for b in boxes[[0, 3]]]
    assert summary["all"]["mass"] == pytest.approx(100 * np.mean(shares), rel=1e-5)
    assert summary["all"]["mass"] == pytest.approx(summary["all"]["share"], rel=1e-5)
