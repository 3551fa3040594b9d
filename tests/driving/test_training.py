"""Training: the loss falls, runs are deterministic and resumable, checkpoints load safely or fail clearly."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from examples.driving.evaluation.scoring import predict, score
from examples.driving.model.driving import DrivingModel, ModelConfig
from examples.driving.training.checkpoint import CheckpointError, load_checkpoint
from examples.driving.training.config import get_preset
from examples.driving.training.loop import CHECKPOINT, RunConfig, load_model, train
from examples.driving.training.losses import class_weights, explanation_loss, trajectory_loss


def test_loss_decreases_on_a_fixed_batch(preset, train_data):
    model = DrivingModel(preset.backbone, ModelConfig())
    weights = class_weights(train_data.class_frequencies())
    batch = train_data.batch(np.arange(0, len(train_data), len(train_data) // 6)[:6])
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        outputs = model(batch["frames"], batch["blinker"])
        loss = trajectory_loss(outputs["trajectory"], batch["trajectory"])
        loss = loss + explanation_loss(outputs["logits"], batch["cause"], weights)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses


def state(model):
    return {name: value.clone() for name, value in model.state_dict().items()}


def assert_same_state(first, second):
    assert first.keys() == second.keys()
    for name in first:
        torch.testing.assert_close(first[name], second[name], rtol=0, atol=0, msg=name)


def test_same_seed_same_model_and_other_seed_other_model(preset, train_data):
    run = RunConfig(preset=preset.replace(steps=3))
    first = train(run, train_data, progress=False).model
    again = train(run, train_data, progress=False).model
    other = train(RunConfig(preset=run.preset, seed=1), train_data, progress=False).model
    assert_same_state(state(first), state(again))
    assert not torch.equal(first.driver.decoder.head.weight, other.driver.decoder.head.weight)


def test_resuming_continues_as_if_never_interrupted(tmp_path, preset, train_data, monkeypatch):
    run = RunConfig(preset=preset.replace(steps=4))
    whole = train(run, train_data, tmp_path / "whole", progress=False)
    original, calls = type(train_data).batch, []

    def interrupted_at_the_third_step(self, indices):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, indices)

    monkeypatch.setattr(type(train_data), "batch", interrupted_at_the_third_step)
    with pytest.raises(KeyboardInterrupt):
        train(run, train_data, tmp_path / "parts", progress=False, checkpoint_every=2)
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "parts" / CHECKPOINT)[1]["step"] == 2
    resumed = train(run, train_data, tmp_path / "parts", progress=False)
    assert_same_state(state(whole.model), state(resumed.model))
    assert len(resumed.losses) == 4


def test_a_finished_run_resumed_with_more_steps_trains_on(tmp_path, preset, train_data):
    # At a constant rate, 2 steps then 2 more are the 4-step run; a schedule over --steps would differ.
    constant = preset.replace(warmup_steps=0, schedule="constant")
    whole = train(RunConfig(preset=constant.replace(steps=4)), train_data, tmp_path / "whole", progress=False)
    train(RunConfig(preset=constant.replace(steps=2)), train_data, tmp_path / "parts", progress=False)
    resumed = train(
        RunConfig(preset=constant.replace(steps=4)), train_data, tmp_path / "parts", progress=False
    )
    assert_same_state(state(whole.model), state(resumed.model))


def test_checkpoint_round_trip(tmp_path, preset, train_data, test_data):
    trained = train(RunConfig(preset=preset.replace(steps=2)), train_data, tmp_path, progress=False)
    run, model = load_model(tmp_path / CHECKPOINT)
    assert run == RunConfig(preset=preset.replace(steps=2))
    expected, restored = predict(trained.model, test_data), predict(model, test_data)
    np.testing.assert_array_equal(expected["probabilities"], restored["probabilities"])
    result = score(test_data, restored)
    assert set(result) >= {"ap", "map", "chance_map", "driver_error_m"}
    assert 0 <= result["map"] <= 100


def test_a_checkpoint_of_another_configuration_is_not_resumed(tmp_path, preset, train_data):
    train(
        RunConfig(preset=preset.replace(steps=1), model=ModelConfig(method="driver")),
        train_data,
        tmp_path,
        progress=False,
    )
    with pytest.raises(CheckpointError, match=r"another configuration \(differs in \['model'\]\)"):
        train(RunConfig(preset=preset.replace(steps=1)), train_data, tmp_path, progress=False)


def test_corrupt_or_foreign_checkpoints_fail_clearly(tmp_path, preset, train_data):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match=r"garbage\.pt is corrupt or not a checkpoint"):
        load_model(garbage)
    train(RunConfig(preset=preset.replace(steps=1)), train_data, tmp_path / "run", progress=False)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((tmp_path / "run" / CHECKPOINT).read_bytes()[:2000])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_model(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="expected format 'fusionlib-driving/1', got None"):
        load_model(foreign)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_model(tmp_path / "missing.pt")


def test_learning_rate_warms_up_then_follows_a_half_cosine_to_zero():
    preset = get_preset("tiny").replace(steps=100, learning_rate=0.01, warmup_steps=10, schedule="cosine")
    rates = [preset.training.learning_rate_at(step) for step in range(100)]
    for step, rate in enumerate(rates):
        warm = min(1.0, (step + 1) / 10)
        assert rate == pytest.approx(0.01 * warm * 0.5 * (1 + math.cos(math.pi * step / 100)), rel=1e-12)
    assert rates[0] == pytest.approx(0.001 * 0.5 * (1 + math.cos(0.0)))
    assert max(rates) < 0.01
    assert rates[-1] < 1e-5
    constant = preset.replace(warmup_steps=0, schedule="constant")
    assert {constant.training.learning_rate_at(step) for step in range(100)} == {0.01}


def record_adam_rates(monkeypatch) -> list[float]:
    """The learning rate of every Adam step taken from now on, in order."""
    seen: list[float] = []
    original = torch.optim.Adam.step

    def step(self, *args, **kwargs):
        seen.append(self.param_groups[0]["lr"])
        return original(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", step)
    return seen


def test_training_sets_the_scheduled_rate_on_every_step(monkeypatch, preset, train_data):
    seen = record_adam_rates(monkeypatch)
    preset = preset.replace(steps=4, warmup_steps=2, schedule="cosine")
    train(RunConfig(preset=preset, model=ModelConfig(method="driver")), train_data, progress=False)
    assert seen == pytest.approx([preset.training.learning_rate_at(step) for step in range(4)], rel=1e-12)
    assert seen[0] == pytest.approx(preset.training.learning_rate / 2)
    assert seen[1] < preset.training.learning_rate


def test_an_unknown_schedule_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match=r"schedule must be one of \['constant', 'cosine'\], got 'linear'"):
        get_preset("tiny").replace(schedule="linear")


def test_a_preset_holds_four_concerns_and_replace_routes_each_setting_to_its_own():
    tiny = get_preset("tiny")
    changed = tiny.replace(steps=5, height=40, test_drives=2, warmup_steps=3)
    assert (changed.training.steps, changed.training.warmup_steps) == (5, 3)
    assert (changed.world.height, changed.world.width) == (40, tiny.world.width)
    assert (changed.evaluation.test_drives, changed.evaluation.val_drives) == (2, tiny.evaluation.val_drives)
    assert changed.backbone == tiny.backbone
    assert changed.training.batch_size == tiny.training.batch_size
    assert [changed.drives(split) for split in ("train", "val", "test")] == [
        tiny.training.train_drives,
        tiny.evaluation.val_drives,
        2,
    ]
    with pytest.raises(ValueError, match="split must be one of"):
        tiny.drives("validation")
    with pytest.raises(TypeError, match="unknown setting 'stepz'"):
        tiny.replace(stepz=5)
    with pytest.raises(ValueError, match="frames of 16x16 pixels"):
        tiny.replace(height=16, width=16)


def test_an_explainer_fitted_with_the_cosine_schedule_decays_its_rate_to_zero(monkeypatch):
    from examples.driving.model.driving import LayerExplainer
    from examples.driving.studies.features import Features, fit_explainer

    seen = record_adam_rates(monkeypatch)
    causes = torch.arange(20) % 7
    features = Features({"layer3": torch.randn(20, 6)}, causes)
    fit_explainer(LayerExplainer("layer3", 6, hidden=4), features, seed=0, steps=8, learning_rate=0.01,
                  schedule="cosine")  # fmt: skip
    assert seen == pytest.approx([0.01 * (1 + math.cos(math.pi * s / 8)) / 2 for s in range(8)], rel=1e-12)
    seen.clear()
    fit_explainer(LayerExplainer("layer3", 6, hidden=4), features, seed=0, steps=3, learning_rate=0.01)
    assert seen == [0.01] * 3
    with pytest.raises(ValueError, match=r"schedule must be one of \['constant', 'cosine'\], got 'step'"):
        fit_explainer(LayerExplainer("layer3", 6), features, seed=0, steps=1, schedule="step")


def test_the_loss_weighs_the_explanation_by_the_presets_weight(monkeypatch, preset, train_data):
    minimized = []
    original = torch.Tensor.backward

    def backward(self, *args, **kwargs):
        minimized.append(float(self.detach()))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(torch.Tensor, "backward", backward)
    weighted = preset.replace(steps=3, explanation_weight=3.0)
    trained = train(RunConfig(preset=weighted), train_data, progress=False)
    expected = [driving + 3.0 * explaining for driving, explaining in trained.losses]
    assert minimized == pytest.approx(expected, rel=1e-6)
    assert all(explaining > 0.1 for _, explaining in trained.losses)  # the weight multiplies something
    # Weighted 0, the explanation loss leaves the explainer where it was built.
    torch.manual_seed(0)
    built = DrivingModel(preset.backbone, ModelConfig())
    unweighted = train(
        RunConfig(preset=preset.replace(steps=2, explanation_weight=0.0)), train_data, progress=False
    )
    for name, value in built.explainer.state_dict().items():
        assert torch.equal(unweighted.model.explainer.state_dict()[name], value), name
