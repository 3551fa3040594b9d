"""Training: the loss falls, runs are deterministic and resumable, checkpoints load safely or fail clearly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from examples.driving.evaluation.scoring import predict, score
from examples.driving.model.driving import DrivingModel, ModelConfig
from examples.driving.training.checkpoint import CheckpointError, load_checkpoint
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


def test_resuming_continues_as_if_never_interrupted(tmp_path, preset, train_data):
    whole = train(RunConfig(preset=preset.replace(steps=4)), train_data, tmp_path / "whole", progress=False)
    train(RunConfig(preset=preset.replace(steps=2)), train_data, tmp_path / "parts", progress=False)
    assert load_checkpoint(tmp_path / "parts" / CHECKPOINT)[1]["step"] == 2
    resumed = train(RunConfig(preset=preset.replace(steps=4)), train_data, tmp_path / "parts", progress=False)
    assert_same_state(state(whole.model), state(resumed.model))
    assert len(resumed.losses) == 4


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
