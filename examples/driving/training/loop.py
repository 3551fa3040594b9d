"""Joint training of the driver and its explainer, its checkpoints, and the run's configuration.

Batches are drawn with replacement, as the official code's sampler does, from a generator seeded by
``(seed, step)``: a resumed run draws the batches the uninterrupted run would have drawn, and under
``torchrun`` each process takes its share of the same global batch.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel

from ..data.samples import DrivingData
from ..model.backbone import BackboneSpec
from ..model.driving import DrivingModel, ModelConfig
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import EvaluationSpec, Preset, TrainingSpec, WorldSpec, get_preset, nested_preset
from .distributed import Process
from .losses import class_weights, explanation_loss, trajectory_loss
from .sampling import draw_batch, loss_weights

CHECKPOINT = "checkpoint.pt"


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a training run (saved in its checkpoint)."""

    preset: Preset = field(default_factory=lambda: get_preset("tiny"))
    model: ModelConfig = field(default_factory=ModelConfig)
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe values (tuples become lists), as they come back from a checkpoint."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RunConfig:
        """The run a checkpoint's configuration describes (the flat preset of checkpoints saved before
        the preset's split included); ``TypeError`` naming a wrong-typed field."""
        check_field_types(RunConfig, values, "", skip=("preset", "model"))
        check_field_types(ModelConfig, values["model"], "model")
        if not isinstance(values["preset"], dict):
            raise TypeError(f"config field preset must be a mapping, got {type(values['preset']).__name__}")
        preset = nested_preset(values["preset"])
        concerns = {"world": WorldSpec, "backbone": BackboneSpec, "training": TrainingSpec,
                    "evaluation": EvaluationSpec}  # fmt: skip
        for name, concern in concerns.items():
            check_field_types(concern, preset.get(name), f"preset.{name}")
        unknown = set(preset) - {"name", *concerns}
        if unknown:
            raise TypeError(f"config field preset: unknown settings {sorted(unknown)}")
        backbone = preset["backbone"]
        built = Preset(
            name=preset["name"],
            world=WorldSpec(**preset["world"]),
            backbone=BackboneSpec(
                stem_mid=backbone["stem_mid"],
                widths=tuple(backbone["widths"]),
                blocks=tuple(backbone["blocks"]),
                stem_pool=backbone.get("stem_pool", False),
            ),
            training=TrainingSpec(**preset["training"]),
            evaluation=EvaluationSpec(**preset["evaluation"]),
        )
        return cls(built, ModelConfig(**values["model"]), values["seed"])


_FIELD_TYPES: dict[str, tuple[type, ...]] = {
    "int": (int,),
    "float": (int, float),
    "str": (str,),
    "bool": (bool,),
}


def check_field_types(cls: type, values: Any, where: str, skip: tuple[str, ...] = ()) -> None:
    """Each field of the dataclass ``cls`` in ``values`` has its annotated type (tuples of ints as lists)."""
    if not isinstance(values, dict):
        raise TypeError(f"config field {where or 'config'} must be a mapping, got {type(values).__name__}")
    for item in dataclasses.fields(cls):
        if item.name in skip or item.name not in values:
            continue  # a missing field is reported by the constructor, naming it
        value, name = values[item.name], f"{where}.{item.name}".lstrip(".")
        annotation = str(item.type)
        if annotation.startswith("tuple[int"):
            ok = isinstance(value, (list, tuple)) and all(
                isinstance(v, int) and not isinstance(v, bool) for v in value
            )
            expected = "a list of ints"
        elif annotation in _FIELD_TYPES:
            allowed = _FIELD_TYPES[annotation]
            ok = isinstance(value, allowed) and (annotation == "bool" or not isinstance(value, bool))
            expected = annotation
        else:
            continue
        if not ok:
            raise TypeError(f"config field {name} must be {expected}, got {value!r} ({type(value).__name__})")


@dataclass
class Trained:
    model: DrivingModel
    losses: list[list[float]]
    """Per step: ``[driving loss, explanation loss]`` (the second is 0 for the driver alone)."""
    class_weights: torch.Tensor


def train(
    run: RunConfig,
    data: DrivingData,
    out: Path | None = None,
    *,
    process: Process | None = None,
    resume: bool = True,
    checkpoint_every: int = 200,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> Trained:
    """Train for ``run.preset.training.steps`` steps; with ``out``, checkpoint there and resume from it."""
    process = process or Process()
    preset = run.preset
    torch.manual_seed(run.seed)
    model = DrivingModel(preset.backbone, run.model)
    weights = class_weights(data.class_frequencies()) if model.explainer is not None else torch.ones(1)
    # Fused: one kernel for all the parameters, where Adam's default on CPU loops over its 84 tensors
    # (about 5 ms of a 75 ms step of the main preset at two threads; fused, under 2 ms).
    optimizer = torch.optim.Adam(model.parameters(), lr=preset.training.learning_rate, fused=True)
    losses: list[list[float]] = []
    start = 0
    path = Path(out) / CHECKPOINT if out is not None else None
    if path is not None and resume and path.exists():
        start, losses = restore(path, run, model, optimizer)
        if process.is_main:
            log(f"resuming from {path} at step {start}")
    network: torch.nn.Module = model
    if process.distributed:
        network = DistributedDataParallel(model)
    model.train()
    steps = range(start, preset.training.steps)
    if progress and process.is_main:
        from tqdm.auto import tqdm

        steps = tqdm(
            steps, desc=f"training {run.model.label}", unit="step", initial=start, total=preset.training.steps
        )
    share = preset.training.balanced_share
    driving_weights = None
    if share > 0:  # drawn partly balanced: each loss weighted back to its own target (`.sampling`)
        driving_weights, weights = (
            torch.from_numpy(w).float() for w in loss_weights(data.class_frequencies(), share)
        )
    for step in steps:
        indices = draw_batch(run.seed, step, preset.training.batch_size, data.causes, share)
        indices = indices[process.rank :: process.world_size]
        for group in optimizer.param_groups:
            group["lr"] = preset.training.learning_rate_at(step)
        batch = data.batch(indices)
        outputs = network(batch["frames"], batch["blinker"])
        sample_weights = None if driving_weights is None else driving_weights[batch["cause"]]
        driving = trajectory_loss(outputs["trajectory"], batch["trajectory"], sample_weights)
        explaining = (
            explanation_loss(outputs["logits"], batch["cause"], weights) if "logits" in outputs else None
        )
        loss = driving if explaining is None else driving + preset.training.explanation_weight * explaining
        values = [driving.item(), 0.0 if explaining is None else explaining.item()]
        if not all(map(math.isfinite, values)):
            raise TrainingError(
                f"step {step + 1}: the loss became non-finite (driving {values[0]}, explanation {values[1]}); "
                f"training stopped{_kept(path)}. Lower --lr (it is {preset.training.learning_rate:g})"
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(values)
        if hasattr(steps, "set_postfix") and step % 10 == 0:
            recent = np.mean(losses[-50:], axis=0)
            steps.set_postfix(drive=f"{recent[0]:.2f} m", explain=f"{recent[1]:.3f}")
        if (
            path is not None
            and process.is_main
            and ((step + 1) % checkpoint_every == 0 or step + 1 == preset.training.steps)
        ):
            if not all(torch.isfinite(p).all() for p in model.parameters()):
                raise TrainingError(
                    f"step {step + 1}: the model's parameters became non-finite; not saved{_kept(path)}. "
                    f"Lower --lr (it is {preset.training.learning_rate:g})"
                )
            state = {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "losses": torch.tensor(losses),
            }
            save_checkpoint(path, config=run.to_dict(), step=step + 1, state=state)
    model.eval()
    return Trained(model, losses, weights)


class TrainingError(ValueError):
    """Training cannot go on: its loss or its parameters stopped being finite numbers."""


def _kept(path: Path | None) -> str:
    if path is None or not path.exists():
        return ""
    try:
        _, contents = load_checkpoint(path)
    except CheckpointError:
        return ""
    return f"; {path} still holds step {int(contents['step'])}"


def restore(
    path: Path, run: RunConfig, model: DrivingModel, optimizer: torch.optim.Optimizer
) -> tuple[int, list[list[float]]]:
    saved, contents = load_checkpoint(path)
    # A run may be resumed to train longer: every setting but the number of steps must match (a cosine
    # schedule then follows the new number of steps from where the run stopped).
    wanted = without_steps(run.to_dict())
    if without_steps(saved) != wanted:
        changed = sorted(key for key in wanted if without_steps(saved).get(key) != wanted[key])
        raise CheckpointError(
            f"checkpoint {path} was trained with another configuration (differs in {changed}); "
            "choose another --out for this run, or pass --overwrite to replace that one"
        )
    step = int(contents["step"])
    if step > run.preset.training.steps:
        raise CheckpointError(
            f"checkpoint {path} is at step {step}, past --steps {run.preset.training.steps}: train on with --steps "
            f"{step} or more, start over with --no-resume, or use another --out"
        )
    model.load_state_dict(contents["model"])
    optimizer.load_state_dict(contents["optimizer"])
    return step, contents["losses"].tolist()


def current_layout(config: dict[str, Any]) -> dict[str, Any]:
    """A run's configuration with its preset in the current layout and its model's settings complete (a
    checkpoint saved before the preset's split, or before a model setting existed, compares equal to the
    same run now)."""
    model = {**dataclasses.asdict(ModelConfig()), **config.get("model", {})}
    return {**config, "preset": nested_preset(config.get("preset", {})), "model": model}


def without_steps(config: dict[str, Any]) -> dict[str, Any]:
    """A run's configuration without its number of steps (training on is the same run), in the current
    layout (`current_layout`)."""
    config = current_layout(config)
    training = {
        name: value for name, value in config["preset"].get("training", {}).items() if name != "steps"
    }
    return {**config, "preset": {**config["preset"], "training": training}}


def load_model(path: Path) -> tuple[RunConfig, DrivingModel]:
    """Rebuild a trained model from its checkpoint (in eval mode)."""
    saved, contents = load_checkpoint(path)
    try:
        run = RunConfig.from_dict(saved)
        model = DrivingModel(run.preset.backbone, run.model)
        model.load_state_dict(contents["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        raise CheckpointError(f"checkpoint {path} does not match this code's model: {error}") from None
    return run, model.eval()


def store_model(path: Path, model: DrivingModel) -> None:
    """Rewrite the checkpoint at ``path`` with ``model``'s current weights, keeping its configuration,
    step, optimizer state and losses (the main job stores the explainer it fitted after joint training)."""
    config, contents = load_checkpoint(path)
    state = {name: value for name, value in contents.items() if name not in ("format", "config", "step")}
    save_checkpoint(
        path, config=config, step=int(contents["step"]), state={**state, "model": model.state_dict()}
    )
