"""The model: every explainer and fusion, gradient flow, and clear errors for bad names."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl
from examples.driving.model.driving import BASELINES, DrivingModel, ModelConfig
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
    ],
)
def test_bad_names_are_refused_with_the_choices(changes, message):
    with pytest.raises(ValueError, match=message):
        ModelConfig(**changes)
