"""Joint training's batches: uniform, balanced over the causes or a mix, and each loss weighted back."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from examples.driving.training.loop import RunConfig, train
from examples.driving.training.losses import trajectory_loss
from examples.driving.training.sampling import draw_batch, loss_weights

# 1,000 frames of 4 causes, one of them rare (2 %), as the world's causes are against the background.
CAUSES = np.repeat(np.arange(4), [700, 200, 80, 20])[np.random.default_rng(0).permutation(1000)]
FREQUENCIES = np.bincount(CAUSES) / len(CAUSES)
DRAWS = 200_000


def draws(share: float, seed: int = 7) -> np.ndarray:
    return np.concatenate([draw_batch(seed, step, 1000, CAUSES, share) for step in range(DRAWS // 1000)])


def test_without_a_balanced_share_a_batch_is_the_official_uniform_draw():
    expected = np.random.default_rng([3, 11]).integers(len(CAUSES), size=16)
    np.testing.assert_array_equal(draw_batch(3, 11, 16, CAUSES), expected)
    np.testing.assert_array_equal(draw_batch(3, 11, 16, CAUSES, 0.5), draw_batch(3, 11, 16, CAUSES, 0.5))
    assert not np.array_equal(draw_batch(3, 11, 16, CAUSES, 0.5), draw_batch(3, 12, 16, CAUSES, 0.5))


@pytest.mark.parametrize("share", [0.5, 1.0])
def test_each_cause_is_drawn_as_often_as_the_mix_says_and_each_of_its_frames_alike(share):
    drawn = draws(share)
    expected = (1 - share) * FREQUENCIES + share / 4
    shares = np.bincount(CAUSES[drawn], minlength=4) / len(drawn)
    assert np.abs(shares - expected).max() < 5 * np.sqrt(expected.max() / len(drawn))
    rare = np.flatnonzero(CAUSES == 3)
    counts = np.bincount(drawn, minlength=len(CAUSES))[rare]
    each = DRAWS * expected[3] / len(rare)
    assert np.abs(counts - each).max() < 5 * np.sqrt(each)


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_the_loss_weights_bring_each_weighted_mean_back_to_its_target(share):
    values = np.random.default_rng(1).normal(CAUSES.astype(float), 1.0)  # a per-frame loss, cause-dependent
    drawn = draws(share, seed=2)
    driving, explanation = loss_weights(FREQUENCIES, share)
    frames_mean = values.mean()  # the driving loss's target: every frame alike
    # The explanation loss's target: every cause alike.
    causes_mean = np.mean([values[np.equal(CAUSES, c)].mean() for c in range(4)])
    for weights, target in ((driving, frames_mean), (explanation, causes_mean)):
        w = weights[CAUSES[drawn]]
        estimate = (w * values[drawn]).sum() / w.sum()
        spread = np.sqrt((w**2 * (values[drawn] - estimate) ** 2).sum()) / w.sum()
        assert abs(estimate - target) < 5 * spread
    assert abs(frames_mean - causes_mean) > 100 * spread  # the two targets differ: the test can fail


def test_the_loss_weights_at_the_ends_of_the_mix():
    driving, explanation = loss_weights(FREQUENCIES, 0.0)
    np.testing.assert_allclose(driving, 1.0)
    np.testing.assert_allclose(explanation / explanation[0], FREQUENCIES[0] / FREQUENCIES)  # class weights
    driving, explanation = loss_weights(FREQUENCIES, 1.0)
    np.testing.assert_allclose(driving, 4 * FREQUENCIES)
    np.testing.assert_allclose(explanation, 1.0)
    with_absent = loss_weights(np.array([0.5, 0.0, 0.5]), 0.5)
    assert with_absent[0][1] == with_absent[1][1] == 0.0


def test_the_weighted_trajectory_loss_is_the_weighted_mean_of_the_samples_distances():
    generator = torch.Generator().manual_seed(0)
    predicted, target = (torch.randn(5, 13, 2, dtype=torch.float64, generator=generator) for _ in range(2))
    target[4] += 500.0  # an outlier, left out with its weight
    weights = torch.tensor([0.5, 2.0, 1.0, 3.0, 9.0], dtype=torch.float64)
    distances = [
        sum(float(torch.dist(predicted[i, k], target[i, k])) for k in range(13)) / 13 for i in range(4)
    ]
    expected = sum(w * d for w, d in zip(weights[:4].tolist(), distances)) / float(weights[:4].sum())
    assert float(trajectory_loss(predicted, target, weights)) == pytest.approx(expected, rel=1e-12)
    assert float(trajectory_loss(predicted, target)) == pytest.approx(sum(distances) / 4, rel=1e-12)
    ones = torch.ones(5, dtype=torch.float64)
    assert float(trajectory_loss(predicted, target, ones)) == pytest.approx(sum(distances) / 4, rel=1e-12)


def test_training_draws_its_batches_with_the_presets_balanced_share(monkeypatch, preset, train_data):
    drawn = []
    original = type(train_data).batch

    def batch(self, indices):
        drawn.append(np.asarray(indices))
        return original(self, indices)

    monkeypatch.setattr(type(train_data), "batch", batch)
    mixed = preset.replace(steps=3, balanced_share=0.5)
    train(RunConfig(preset=mixed), train_data, progress=False)
    size = mixed.training.batch_size
    for step, indices in enumerate(drawn):
        np.testing.assert_array_equal(indices, draw_batch(0, step, size, train_data.causes, 0.5))
    with pytest.raises(ValueError, match=r"balanced_share must lie in \[0, 1\], got 1.5"):
        preset.replace(balanced_share=1.5)
