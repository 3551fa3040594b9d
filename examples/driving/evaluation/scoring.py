"""A trained model's predictions on a split, and the paper's metrics of them."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..data.samples import DrivingData
from ..model.driving import DrivingModel
from .metrics import (
    absent_causes,
    average_precisions,
    chance_average_precisions,
    driver_error,
    mean_average_precision,
)


@torch.no_grad()
def predict(
    model: DrivingModel, data: DrivingData, batch_size: int = 64, progress: bool = False
) -> dict[str, np.ndarray]:
    """Softmax scores ``(n, 7)`` (absent for the driver alone), trajectories ``(n, 13, 2)`` and, for an
    explainer that attends, its attention ``(n, h, w)`` over the layer's map."""
    model.eval()
    starts = range(0, len(data), batch_size)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="evaluating", unit="batch", leave=False)
    probabilities, trajectories, attention = [], [], []
    for start in starts:
        batch = data.batch(np.arange(start, min(start + batch_size, len(data))))
        outputs = model(batch["frames"], batch["blinker"])
        trajectories.append(outputs["trajectory"].numpy())
        if "logits" in outputs:
            probabilities.append(outputs["logits"].softmax(-1).numpy())
        weights = None if model.explainer is None else model.explainer.attention_weights(outputs)
        if weights is not None:
            attention.append(weights.numpy())
    result = {"trajectories": np.concatenate(trajectories)}
    if probabilities:
        result["probabilities"] = np.concatenate(probabilities)
    if attention:
        result["attention"] = np.concatenate(attention)
    return result


def score(data: DrivingData, predictions: dict[str, np.ndarray]) -> dict[str, Any]:
    """The paper's metrics: per-cause AP, mAP (with chance levels) and the driver's error."""
    result: dict[str, Any] = {
        "frames": len(data),
        "driver_error_m": driver_error(predictions["trajectories"], data.trajectories),
        "chance_ap": chance_average_precisions(data.causes),
        "absent_causes": absent_causes(data.causes),
    }
    result["chance_map"] = mean_average_precision(result["chance_ap"])
    if "probabilities" in predictions:
        result["ap"] = average_precisions(data.causes, predictions["probabilities"])
        result["map"] = mean_average_precision(result["ap"])
    return result
