"""The model: every explainer and fusion, gradient flow, and clear errors for bad names."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl
from examples.driving.model.backbone import LAYER_NAMES
from examples.driving.model.driving import BASELINES, DrivingModel, ModelConfig, SpatialAttention
from examples.driving.training.config import get_preset

PRESET = get_preset("tiny")


def inputs(batch: int = 2):
    frames = torch.randn(batch, 3, PRESET.world.context + 1, PRESET.world.height, PRESET.world.width)
    return frames, torch.tensor([0, 2, 1, 0][:batch])


@pytest.mark.parametrize("fusion", fl.list_fusions())
def test_beef_works_with_every_registered_fusion(fusion):
    model = DrivingModel(PRESET.backbone, ModelConfig(method="beef", fusion=fusion, layer="layer2"))
    outputs = model(*inputs())
    assert outputs["trajectory"].shape == (2, 13, 2)
    assert outputs["logits"].shape == (2, 7)
    assert torch.isfinite(outputs["logits"]).all()


@pytest.mark.parametrize("method", BASELINES)
def test_baselines(method):
    outputs = DrivingModel(PRESET.backbone, ModelConfig(method=method))(*inputs())
    assert ("logits" in outputs) == (method != "driver")


def test_explanation_loss_reaches_the_driver_unless_the_trajectory_is_detached():
    for detach, reaches_decoder in ((False, True), (True, False)):
        model = DrivingModel(PRESET.backbone, ModelConfig(detach_trajectory=detach))
        model(*inputs())["logits"].sum().backward()
        gradient = model.driver.decoder.head.weight.grad
        assert (gradient is not None and bool(gradient.abs().sum() > 0)) == reaches_decoder
        # The layer-3 feature is fused either way, so the backbone always gets the explanation's gradient.
        assert model.driver.backbone.layer3[0].conv1[0][0].weight.grad.abs().sum() > 0


def test_the_blinker_changes_the_predicted_trajectory():
    model = DrivingModel(PRESET.backbone, ModelConfig(method="driver")).eval()
    frames, _ = inputs(1)
    left = model(frames, torch.tensor([1]))["trajectory"]
    right = model(frames, torch.tensor([2]))["trajectory"]
    assert not torch.allclose(left, right)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"method": "oracle"}, "unknown method 'oracle'; choose one of"),
        ({"layer": "layer9"}, r"unknown layer 'layer9'; choose one of \['stem'"),
        ({"fusion": "blokc"}, "blokc"),
        ({"pooling": "max"}, r"unknown pooling 'max'; choose one of \['mean', 'attention'\]"),
        ({"method": "layer", "pooling": "attention"}, "pooling='attention' is BEEF's option; method 'layer'"),
    ],
)
def test_bad_names_are_refused_with_the_choices(changes, message):
    with pytest.raises(ValueError, match=message):
        ModelConfig(**changes)


def test_the_driver_returns_the_maps_asked_for_averaged_over_time():
    model = DrivingModel(PRESET.backbone, ModelConfig(method="driver")).double().eval()
    frames, blinker = inputs()
    with torch.no_grad():
        activations = model.driver.backbone(frames.double())
        outputs = model.driver(frames.double(), blinker, maps=("layer2", "layer3"))
    assert sorted(name for name in outputs if name.endswith("_map")) == ["layer2_map", "layer3_map"]
    for name in ("layer2", "layer3"):
        _b, _c, t, _h, _w = activations[name].shape
        by_hand = sum(activations[name][:, :, step] for step in range(t)) / t
        torch.testing.assert_close(outputs[f"{name}_map"], by_hand, rtol=1e-12, atol=1e-12)
        # The map's space average is the pooled vector the mean-pooling explainers read.
        torch.testing.assert_close(outputs[f"{name}_map"].mean((2, 3)), outputs[name], rtol=1e-12, atol=1e-12)
    assert not any(name.endswith("_map") for name in model.driver(frames.double(), blinker))


def test_spatial_attention_is_a_softmax_weighted_sum_of_the_positions():
    torch.manual_seed(0)
    attention = SpatialAttention(layer_dim=6).double()
    trajectory, feature_map = (
        torch.randn(3, 26, dtype=torch.float64),
        torch.randn(3, 6, 4, 5, dtype=torch.float64),
    )
    weights = attention.weights(trajectory, feature_map)
    assert weights.shape == (3, 4, 5)
    # Brute force: score every position with the scorer alone, softmax over the 20, weigh the positions.
    for b in range(3):
        scores = torch.stack(
            [
                attention.pool.scorer([trajectory[b], feature_map[b, :, i, j]])[0]
                for i in range(4)
                for j in range(5)
            ]
        )
        expected = torch.softmax(scores, 0)
        torch.testing.assert_close(weights[b].flatten(), expected, rtol=1e-12, atol=1e-12)
        pooled = sum(expected[i * 5 + j] * feature_map[b, :, i, j] for i in range(4) for j in range(5))
        torch.testing.assert_close(attention(trajectory, feature_map)[b], pooled, rtol=1e-12, atol=1e-12)


def test_beef_with_attention_fuses_the_attended_feature_and_trains_end_to_end():
    torch.manual_seed(0)
    model = DrivingModel(PRESET.backbone, ModelConfig(pooling="attention")).double()
    assert model.maps == ("layer3",)
    frames, blinker = inputs()
    outputs = model(frames.double(), blinker)
    explainer = model.explainer
    flat = outputs["trajectory"].flatten(1)
    attended = explainer.attention(flat, outputs["layer3_map"])
    expected = explainer.fusion({"trajectory": flat, "layer3": attended})
    torch.testing.assert_close(outputs["logits"], expected, rtol=1e-12, atol=1e-12)
    weights = explainer.attention_weights(outputs)
    torch.testing.assert_close(weights.sum((1, 2)), torch.ones(2, dtype=torch.float64))
    outputs["logits"].sum().backward()
    assert (
        explainer.attention.pool.scorer.projections.linears[0].weight.grad.abs().sum() > 0
    )  # the scorer learns
    assert model.driver.backbone.layer3[0].conv1[0][0].weight.grad.abs().sum() > 0
    # Pooled by mean, nothing attends and the driver computes no map.
    plain = DrivingModel(PRESET.backbone, ModelConfig())
    assert plain.maps == ()
    assert plain.explainer.attention_weights(plain(*inputs())) is None
    assert set(LAYER_NAMES) <= set(outputs)


def test_the_spatial_attention_is_ban_s_bilinear_attention_with_the_trajectory_as_one_token():
    torch.manual_seed(0)
    attention = SpatialAttention(layer_dim=6).double()
    projections, out = attention.pool.scorer.projections.linears, attention.pool.scorer.linear_out
    ban = fl.BilinearAttention(26, 6, glimpses=1, hidden=out.in_features, k=1).double()
    with torch.no_grad():
        for target, source in ((ban.x_projection, projections[0]), (ban.y_projection, projections[1]),
                               (ban.glimpse_logits, out)):  # fmt: skip
            target.weight.copy_(source.weight)
            target.bias.copy_(source.bias)
    trajectory, feature_map = (
        torch.randn(3, 26, dtype=torch.float64),
        torch.randn(3, 6, 4, 5, dtype=torch.float64),
    )
    maps = ban(trajectory[:, None], feature_map.flatten(2).transpose(1, 2))  # (3, 1, 1, 20)
    torch.testing.assert_close(attention.weights(trajectory, feature_map).flatten(1), maps[:, 0, 0])
