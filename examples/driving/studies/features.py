"""Frozen-backbone experiments: the driver's outputs computed once, explainers trained on them alone.

With the driver frozen, an explainer sees fixed vectors (the pooled layers, the predicted trajectory,
the blinker embedding), so comparing ten explainers over three seeds takes seconds per run instead of
a full training each.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import numpy as np
import torch

from ..data.samples import DrivingData
from ..evaluation.metrics import average_precisions
from ..model.backbone import BackboneSpec
from ..model.driving import DrivingModel, Explainer, ModelConfig, build_explainer
from ..training.config import SCHEDULES, scheduled_rate
from ..training.loop import RunConfig
from ..training.loop import train as train_model
from ..training.losses import class_weights, explanation_loss
from ..world.labels import CAUSES

ExplainerT = TypeVar("ExplainerT", bound=torch.nn.Module)
EXPLAINER_STEPS = 3000
EXPLAINER_BATCH = 64
"""The budget of an explainer fitted on frozen features, in every study and the main job's phase."""


@dataclass(frozen=True)
class Features:
    """The frozen driver's outputs for every sample of a split, and the labels."""

    outputs: dict[str, torch.Tensor]
    causes: torch.Tensor

    def __len__(self) -> int:
        return len(self.causes)

    def take(self, indices: np.ndarray) -> dict[str, torch.Tensor]:
        index = torch.from_numpy(indices)
        return {name: value[index] for name, value in self.outputs.items()}


def frozen_driver_features(
    base: RunConfig,
    train_data: DrivingData,
    test_data: DrivingData,
    log: Callable[[str], None],
    progress: bool,
    maps: tuple[str, ...] = (),
) -> tuple[Features, Features]:
    """Train the driver of ``base`` once and return its features on the train and test splits (with the
    spatial maps of the layers ``maps``)."""
    log(f"training the driver once ({base.preset.training.steps} steps), then the explainers on its features")
    driver = train_model(
        replace(base, model=ModelConfig(method="driver")), train_data, progress=progress, log=log
    ).model
    return extract_features(driver, train_data, maps=maps), extract_features(driver, test_data, maps=maps)


def maps_for(configs: list[ModelConfig]) -> tuple[str, ...]:
    """The layers whose spatial maps the explainers of ``configs`` read (those pooling by attention)."""
    return tuple(dict.fromkeys(config.layer for config in configs if config.pooling == "attention"))


@torch.no_grad()
def extract_features(
    model: DrivingModel, data: DrivingData, batch_size: int = 64, maps: tuple[str, ...] = ()
) -> Features:
    """The driver's outputs on every sample of ``data``, with the spatial maps of the layers ``maps``."""
    model.eval()
    chunks: dict[str, list[torch.Tensor]] = {}
    for start in range(0, len(data), batch_size):
        batch = data.batch(np.arange(start, min(start + batch_size, len(data))))
        for name, value in model.driver(batch["frames"], batch["blinker"], maps).items():
            chunks.setdefault(name, []).append(value)
    return Features(
        {name: torch.cat(values) for name, values in chunks.items()}, torch.from_numpy(data.causes)
    )


def train_explainer(
    config: ModelConfig, spec: BackboneSpec, train: Features, *, seed: int, **fit: Any
) -> Explainer:
    """Train only an explainer on frozen features, with the same class-weighted loss as joint training
    (``fit``: `fit_explainer`'s ``steps``, ``batch_size``, ``learning_rate``)."""
    torch.manual_seed(seed)
    explainer = build_explainer(config, spec)
    if explainer is None:
        raise ValueError(f"method {config.method!r} has no explainer to train")
    return fit_explainer(explainer, train, seed=seed, **fit)


def fit_explainer(
    explainer: ExplainerT,
    train: Features,
    *,
    seed: int,
    steps: int = EXPLAINER_STEPS,
    batch_size: int = EXPLAINER_BATCH,
    learning_rate: float = 1e-3,
    schedule: str = "constant",
) -> ExplainerT:
    """Fit a built explainer on frozen features (Adam, class-weighted loss, batches drawn from ``seed``);
    eval mode after. Dropout draws from torch's global generator, as it was left by building.

    ``schedule``: ``constant``, or ``cosine`` (half a cosine from ``learning_rate`` down to 0 at
    ``steps``: the fit ends where it settled rather than wherever its last steps left it)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {list(SCHEDULES)}, got {schedule!r}")
    weights = class_weights(np.bincount(train.causes.numpy(), minlength=len(CAUSES)) / len(train))
    # Fused: one kernel for all parameters, where the loop over a BLOCK explainer's 14 small tensors was up
    # to a third of its step (a BEEF fit 1.2x to 2x faster, by the CPU).
    optimizer = torch.optim.Adam(explainer.parameters(), lr=learning_rate, fused=True)
    explainer.train()
    for step in range(steps):
        optimizer.param_groups[0]["lr"] = scheduled_rate(learning_rate, step, steps, schedule)
        indices = np.random.default_rng([seed, step]).integers(len(train), size=batch_size)
        loss = explanation_loss(
            explainer(train.take(indices)), train.causes[torch.from_numpy(indices)], weights
        )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return explainer.eval()


@torch.no_grad()
def explainer_probabilities(explainer: torch.nn.Module, features: Features) -> np.ndarray:
    return explainer(features.outputs).softmax(-1).numpy()


@torch.no_grad()
def explainer_attention(explainer: Explainer, features: Features) -> np.ndarray | None:
    """The explainer's attention over a split's frames ``(n, h, w)``; None for one that does not attend."""
    weights = explainer.attention_weights(features.outputs)
    return None if weights is None else weights.numpy()


def explainer_precisions(
    explainer: torch.nn.Module, features: Features
) -> tuple[np.ndarray, dict[str, float]]:
    """The explainer's softmax scores on a split's features ``(n, 7)``, and its AP per cause against the
    split's labels."""
    probabilities = explainer_probabilities(explainer, features)
    return probabilities, average_precisions(features.causes.numpy(), probabilities)
