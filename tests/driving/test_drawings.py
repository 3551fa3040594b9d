"""The explanation pictures: the cause's box outlined, and the attention laid over the frame it weighs."""

from __future__ import annotations

import numpy as np

from examples.driving.evaluation.drawings import draw_panel


def predictions_for(data, attention=None):
    rng = np.random.default_rng(0)
    probabilities = rng.dirichlet(np.ones(7), size=len(data))
    predictions = {"trajectories": data.trajectories, "probabilities": probabilities}
    if attention is not None:
        predictions["attention"] = attention
    return predictions


def test_a_panel_outlines_the_cause_and_lays_the_attention_over_the_frame(test_data):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    in_view = np.flatnonzero(np.isfinite(test_data.cause_boxes).all(-1))
    index = int(in_view[0])
    height, width = test_data.frames.shape[1:3]
    attention = np.random.default_rng(1).random((len(test_data), 3, 4))
    figure, axes = plt.subplots(1, 2)
    draw_panel(axes, test_data, index, predictions_for(test_data, attention))
    frame, overlay = axes[0].images
    np.testing.assert_array_equal(frame.get_array(), test_data.frames[index])
    # The attention, scaled to its peak, covers the whole frame: cell (i, j) over its part of it.
    np.testing.assert_allclose(overlay.get_array(), attention[index] / attention[index].max())
    assert overlay.get_extent() == [-0.5, width - 0.5, height - 0.5, -0.5]
    (box,) = [patch for patch in axes[0].patches if isinstance(patch, Rectangle)]
    top, bottom, left, right = test_data.cause_boxes[index]
    assert box.get_xy() == (left - 0.5, top - 0.5)
    assert (box.get_width(), box.get_height()) == (right - left, bottom - top)
    plt.close(figure)
    # A background frame has no box; predictions without attention draw the frame alone.
    background = int(np.flatnonzero(test_data.causes == 0)[0])
    figure, axes = plt.subplots(1, 2)
    draw_panel(axes, test_data, background, predictions_for(test_data))
    assert len(axes[0].images) == 1 and not axes[0].patches
    plt.close(figure)
