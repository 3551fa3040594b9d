"""Evaluation: per-cause average precision and mAP as HDD reports them, and the driver's error."""

from __future__ import annotations

import numpy as np

from ..world.labels import CAUSES

FOREGROUND = CAUSES[1:]


def average_precisions(causes: np.ndarray, probabilities: np.ndarray) -> dict[str, float]:
    """AP x 100 of each foreground cause, one-vs-rest over all frames (scikit-learn's definition).

    A cause with no positive frame has no AP: it is reported as NaN and left out of the mAP.

    Args:
        causes: ``(n,)`` true classes.
        probabilities: ``(n, 7)`` softmax scores.
    """
    from sklearn.metrics import average_precision_score

    causes, probabilities = np.asarray(causes), np.asarray(probabilities)
    if probabilities.shape != (len(causes), len(CAUSES)):
        raise ValueError(
            f"probabilities must have shape ({len(causes)}, {len(CAUSES)}), got {probabilities.shape}"
        )
    result = {}
    for index, name in enumerate(FOREGROUND, start=1):
        positives = causes == index
        result[name] = (
            float(average_precision_score(positives, probabilities[:, index]) * 100)
            if positives.any()
            else float("nan")
        )
    return result


def mean_average_precision(precisions: dict[str, float]) -> float:
    """The plain mean of the foreground APs (background is excluded, as in the paper)."""
    values = [value for value in precisions.values() if not np.isnan(value)]
    return float(np.mean(values)) if values else float("nan")


def chance_average_precisions(causes: np.ndarray) -> dict[str, float]:
    """The AP x 100 a scorer that knows nothing gets on average: each cause's frequency.

    A cause with no positive frame is NaN, as in `average_precisions`, so both mAPs average the same
    causes.
    """
    causes = np.asarray(causes)
    result = {}
    for index, name in enumerate(FOREGROUND, start=1):
        frequency = (causes == index).mean() if len(causes) else 0.0
        result[name] = float(frequency * 100) if frequency > 0 else float("nan")
    return result


def absent_causes(causes: np.ndarray) -> list[str]:
    """The foreground causes with no frame in ``causes``: left out of the mAP and of the chance mAP."""
    present = set(np.asarray(causes).tolist())
    return [name for index, name in enumerate(FOREGROUND, start=1) if index not in present]


def driver_error(predicted: np.ndarray, target: np.ndarray) -> float:
    """Mean L2 distance in metres over the 6 future points (the paper's "Driver MSE", not squared)."""
    predicted, target = np.asarray(predicted), np.asarray(target)
    return float(np.linalg.norm(predicted[:, -6:] - target[:, -6:], axis=-1).mean())
