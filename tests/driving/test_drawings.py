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
    (frame,) = axes[0].images
    np.testing.assert_array_equal(frame.get_array(), test_data.frames[index])
    # The attention, scaled to its peak, covers the whole frame: a 3 x 4 map of a 36 x 64 frame has
    # stride 16, its cells centred on pixels 0, 16, 32 (rows) and 0, 16, 32, 48 (columns), their edges
    # halfway between (imshow draws pixel p's centre at p).
    assert (height, width) == (36, 64)
    (overlay,) = axes[0].collections
    np.testing.assert_allclose(overlay.get_array().reshape(3, 4), attention[index] / attention[index].max())
    corners = overlay.get_coordinates()
    np.testing.assert_allclose(corners[:, 0, 1], np.array([0, 8.5, 24.5, 36]) - 0.5)
    np.testing.assert_allclose(corners[0, :, 0], np.array([0, 8.5, 24.5, 40.5, 64]) - 0.5)
    (box,) = [patch for patch in axes[0].patches if isinstance(patch, Rectangle)]
    top, bottom, left, right = test_data.cause_boxes[index]
    assert box.get_xy() == (left - 0.5, top - 0.5)
    assert (box.get_width(), box.get_height()) == (right - left, bottom - top)
    plt.close(figure)
    # A background frame has no box; predictions without attention draw the frame alone.
    background = int(np.flatnonzero(test_data.causes == 0)[0])
    figure, axes = plt.subplots(1, 2)
    draw_panel(axes, test_data, background, predictions_for(test_data))
    assert len(axes[0].images) == 1
    assert not axes[0].patches
    plt.close(figure)
