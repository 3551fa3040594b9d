"""Pictures of the model explaining itself on a drive: frames, trajectories from above, the cause.

``explanation_strip`` draws selected frames side by side (a PNG); ``explanation_gif`` animates every
frame of the span. Each panel shows the camera frame, the predicted (blue) and true (black) trajectories
seen from above (past dashed, future solid), and the predicted cause with its probability beside the
annotated one. Where the world records the cause's object, its box is outlined (dashed, green); where
the explainer attends (``predictions["attention"]``, ``(n, h, w)``), its attention over the layer's map
is laid over the frame, each cell on the pixels nearest its centre (`.attention.cell_edges`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..data.samples import DrivingData
from ..training.files import write_atomically
from ..world.labels import BLINKERS, CAUSES
from .attention import cell_edges, cell_stride

CAUSE_PHRASES = (
    "nothing",
    "congestion",
    "a stop sign",
    "a red light",
    "a crossing vehicle",
    "a parked vehicle",
    "a crossing pedestrian",
)


def describe_frame(data: DrivingData, index: int, predictions: dict[str, np.ndarray]) -> str:
    """One sentence: what the model predicts for the frame, why, and what was annotated."""
    motion = describe_motion(predictions["trajectories"][index])
    truth = CAUSES[int(data.causes[index])]
    if "probabilities" not in predictions:
        return f"{motion} (annotated cause: {truth})"
    probabilities = predictions["probabilities"][index]
    cause = int(probabilities.argmax())
    reason = "no particular cause" if cause == 0 else f"because of {CAUSE_PHRASES[cause]}"
    return f"{motion}, {reason} (p = {probabilities[cause]:.2f}); annotated: {truth}"


def describe_motion(trajectory: np.ndarray, fps: float = 3.0) -> str:
    """The predicted manoeuvre in words, from the predicted trajectory ``(13, 2)`` alone."""
    horizon = (len(trajectory) // 2) / fps
    speed = float(np.linalg.norm(trajectory[6] - trajectory[5])) * fps
    lateral, forward = (float(value) for value in trajectory[-1])
    if forward < 2.0:
        action = "stays stopped" if speed < 1.0 else "stops"
    elif forward < 0.8 * speed * horizon:
        action = "slows down"
    elif forward > 1.2 * speed * horizon:
        action = "speeds up"
    else:
        action = "drives on"
    if abs(lateral) > 1.0:
        action += f", moving {abs(lateral):.1f} m to the {'left' if lateral > 0 else 'right'}"
    return f"predicted: {action} ({forward:.0f} m in {horizon:.0f} s)"


def draw_panel(axes: Any, data: DrivingData, index: int, predictions: dict[str, np.ndarray]) -> None:
    image_axis, map_axis = axes
    image_axis.imshow(data.frames[index], interpolation="nearest")
    height, width = data.frames.shape[1:3]
    if "attention" in predictions:
        weights = predictions["attention"][index]
        stride = cell_stride(weights.shape, (height, width))
        rows, cols = cell_edges(weights.shape[0], height, stride), cell_edges(weights.shape[1], width, stride)
        # imshow puts pixel p's centre at p, so a pixel edge e is drawn at e - 0.5.
        image_axis.pcolormesh(
            cols - 0.5, rows - 0.5, weights / weights.max(), cmap="magma", alpha=0.55, vmin=0.0, vmax=1.0
        )
        image_axis.set_xlim(-0.5, width - 0.5)
        image_axis.set_ylim(height - 0.5, -0.5)
    if data.cause_boxes is not None and np.isfinite(data.cause_boxes[index]).all():
        from matplotlib.patches import Rectangle

        top, bottom, left, right = data.cause_boxes[index]
        image_axis.add_patch(
            Rectangle(
                (left - 0.5, top - 0.5), right - left, bottom - top,
                fill=False, edgecolor="lime", linestyle="--", linewidth=0.8,
            )
        )  # fmt: skip
    image_axis.set_axis_off()
    truth = CAUSES[int(data.causes[index])]
    title = f"true: {truth}\nblinker: {BLINKERS[int(data.blinkers[index])]}"
    if "probabilities" in predictions:
        probabilities = predictions["probabilities"][index]
        cause = int(probabilities.argmax())
        title = f"pred: {CAUSES[cause]} ({probabilities[cause]:.2f})\n" + title
    image_axis.set_title(title, fontsize=7)
    for trajectory, color in (
        (data.trajectories[index], "black"),
        (predictions["trajectories"][index], "tab:blue"),
    ):
        map_axis.plot(trajectory[:7, 0], trajectory[:7, 1], linestyle="--", color=color, linewidth=1)
        map_axis.plot(
            trajectory[6:, 0], trajectory[6:, 1], linestyle="-", marker=".", color=color, linewidth=1
        )
    map_axis.set_xlim(8, -8)  # x points left: draw it to the left
    map_axis.set_ylim(-25, 25)
    map_axis.set_aspect("equal")
    map_axis.tick_params(labelsize=5)


def explanation_strip(
    data: DrivingData, indices: np.ndarray, predictions: dict[str, np.ndarray], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = len(indices)
    figure, axes = plt.subplots(
        2, columns, figsize=(1.6 * columns, 4.2), squeeze=False, height_ratios=(1, 1.6)
    )
    for column, index in enumerate(indices):
        draw_panel(axes[:, column], data, int(index), predictions)
    figure.tight_layout()
    write_atomically(path, lambda handle: figure.savefig(handle, format="png", dpi=110))
    plt.close(figure)


def explanation_gif(
    data: DrivingData, indices: np.ndarray, predictions: dict[str, np.ndarray], path: Path, fps: float = 3.0
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    images = []
    for index in indices:
        figure, axes = plt.subplots(1, 2, figsize=(4.4, 2.6), width_ratios=(1.8, 1))
        draw_panel(axes, data, int(index), predictions)
        figure.tight_layout()
        canvas = FigureCanvasAgg(figure)
        canvas.draw()
        images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3]))
        plt.close(figure)
    write_atomically(
        path,
        lambda handle: images[0].save(
            handle, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
        ),
    )
