"""Metrics and losses against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from examples.driving.evaluation.metrics import (
    absent_causes,
    average_precisions,
    chance_average_precisions,
    driver_error,
    mean_average_precision,
)
from examples.driving.training.losses import class_weights, explanation_loss, trajectory_loss
from examples.driving.world.labels import CAUSES


def scores_for(cause: int, values: list[float]) -> np.ndarray:
    probabilities = np.full((len(values), 7), 0.01)
    probabilities[:, cause] = values
    return probabilities


def test_average_precision_by_hand():
    # Ranked: positive, negative, positive, negative -> precisions at the positives 1/1 and 2/3.
    causes = np.array([1, 0, 1, 0])
    precisions = average_precisions(causes, scores_for(1, [0.9, 0.8, 0.7, 0.1]))
    assert precisions["congestion"] == pytest.approx((1 + 2 / 3) / 2 * 100)
    # Causes that never occur have no AP and do not count in the mAP.
    assert math.isnan(precisions["red light"])
    assert mean_average_precision(precisions) == pytest.approx(precisions["congestion"])


def test_perfect_ranking_scores_100_and_chance_is_the_frequency():
    causes = np.array([2, 2, 0, 0, 0, 0, 0, 0])
    assert (
        average_precisions(causes, scores_for(2, [0.9, 0.8, 0.3, 0.2, 0.1, 0.1, 0.1, 0.1]))["stop sign"]
        == 100
    )
    assert chance_average_precisions(causes)["stop sign"] == pytest.approx(25.0)


def test_probabilities_of_the_wrong_shape_are_refused():
    with pytest.raises(ValueError, match=r"probabilities must have shape \(3, 7\)"):
        average_precisions(np.zeros(3, int), np.zeros((3, 6)))


def test_driver_error_is_the_mean_distance_over_the_future_points():
    predicted = np.zeros((2, 13, 2))
    target = np.zeros((2, 13, 2))
    target[0, 7:] = [3.0, 4.0]  # 5 m off on every future point of sample 0
    target[:, :6] = 100.0  # past points do not count
    assert driver_error(predicted, target) == pytest.approx(2.5)


def test_trajectory_loss_is_a_mean_distance_without_gps_outliers():
    predicted = torch.zeros(3, 13, 2)
    target = torch.zeros(3, 13, 2)
    target[0] = torch.tensor([0.0, 2.0])
    target[1] = torch.tensor([6.0, 8.0])
    target[2] = torch.tensor([0.0, 500.0])  # a GPS jump: left out
    assert trajectory_loss(predicted, target).item() == pytest.approx((2 + 10) / 2)


def test_class_weights_are_inverse_frequencies_and_refuse_absent_classes():
    frequencies = np.array([0.5, 0.25, 0.125, 0.125, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"no training frame of \['crossing vehicle'"):
        class_weights(frequencies)
    weights = class_weights(np.full(7, 1 / 7) * np.array([4, 1, 1, 0.5, 0.5, 0.5, 0.5]) / (8 / 7))
    logits = torch.randn(5, 7, dtype=torch.float64)
    causes = torch.tensor([0, 1, 3, 3, 6])
    expected = sum(-weights[c].double() * logits[i].log_softmax(-1)[c] for i, c in enumerate(causes))
    expected = expected / weights[causes].double().sum()
    assert explanation_loss(logits, causes, weights.double()).item() == pytest.approx(expected.item())
    torch.testing.assert_close(weights[0] / weights[1], torch.tensor(0.25))


def test_map_and_chance_map_leave_out_the_same_absent_causes():
    # No crossing-vehicle, parked-car or pedestrian frame: a scorer that knows nothing (uniform scores)
    # must land on the chance mAP, not above it.
    causes = np.array([0, 0, 0, 1, 1, 2, 3, 0, 2, 0, 0, 3])
    uniform = np.full((len(causes), len(CAUSES)), 1 / len(CAUSES))
    precisions, chance = average_precisions(causes, uniform), chance_average_precisions(causes)
    assert absent_causes(causes) == ["crossing vehicle", "parked vehicle", "crossing pedestrian"]
    assert [name for name, value in chance.items() if np.isnan(value)] == absent_causes(causes)
    assert [name for name, value in precisions.items() if np.isnan(value)] == absent_causes(causes)
    # With tied scores sklearn's AP of a cause is its frequency: the two mAPs are equal.
    expected = np.mean([2 / 12, 2 / 12, 2 / 12]) * 100
    assert mean_average_precision(precisions) == pytest.approx(expected)
    assert mean_average_precision(chance) == pytest.approx(expected)
