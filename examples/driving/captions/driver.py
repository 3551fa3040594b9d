"""The end-to-end driver of the BDD-X setting, its training, and the per-frame features captions attend to.

As in the official code (``models/networks/bdd.py``): the R(2+1)D backbone's output (the space-time
pooled last stage, the *decision features*), with the speed and the goal direction appended, goes
through one linear layer to the standardised course change and acceleration; the loss is the sum of the
two mean squared errors. Once trained, the driver is frozen and run once over every frame, and the
caption model reads its pooled activations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..data.samples import DrivingData
from ..model.backbone import LAYER_NAMES, BackboneSpec, R2Plus1D, pool_activations
from .controls import Controls, ControlStatistics

__all__ = ["ControlDriver", "DriverFeatures", "driver_errors", "extract_driver_features", "train_driver"]


class ControlDriver(nn.Module):
    """R(2+1)D, then ``Linear(output + 2 -> 2)`` on [decision features; speed; goal direction].

    Shape:
        - frames ``(b, 3, t, h, w)``, signals ``(b, 2)`` (speed m/s, goal direction degrees, raw).
        - output: ``{"controls": (b, 2) standardised course change and acceleration, "stem" ... "layer4":
          (b, c) pooled activations, "output": (b, c4) the decision features (pooled layer4)}``.
    """

    def __init__(self, spec: BackboneSpec) -> None:
        super().__init__()
        self.backbone = R2Plus1D(spec)
        self.head = nn.Linear(spec.widths[-1] + 2, 2)

    def forward(self, frames: torch.Tensor, signals: torch.Tensor) -> dict[str, torch.Tensor]:
        pooled = pool_activations(self.backbone(frames), LAYER_NAMES)
        pooled["output"] = pooled["layer4"]
        pooled["controls"] = self.head(torch.cat([pooled["output"], signals], dim=-1))
        return pooled


def _signals_and_targets(controls: Controls, stats: ControlStatistics) -> tuple[torch.Tensor, torch.Tensor]:
    """The driver's scalar inputs and standardised targets for every frame, stacked once per split."""
    return torch.from_numpy(controls.inputs()), torch.from_numpy(stats.standardise(controls.targets()))


def train_driver(
    spec: BackboneSpec,
    data: DrivingData,
    controls: Controls,
    stats: ControlStatistics,
    *,
    steps: int,
    batch_size: int,
    learning_rate: float,
    seed: int,
    log: Callable[[str], None] = print,
) -> tuple[ControlDriver, list[float]]:
    """Adam on MSE(course) + MSE(acceleration), batches drawn with replacement from ``(seed, step)``."""
    torch.manual_seed(seed)
    driver = ControlDriver(spec)
    optimizer = torch.optim.Adam(driver.parameters(), lr=learning_rate)
    losses = []
    signals, targets = _signals_and_targets(controls, stats)
    driver.train()
    for step in range(steps):
        indices = np.random.default_rng([seed, step]).integers(len(data), size=batch_size)
        rows = torch.from_numpy(indices)
        predicted = driver(data.batch(indices)["frames"], signals[rows])["controls"]
        loss = ((predicted - targets[rows]) ** 2).mean(0).sum()  # MSE of each column, summed
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        if (step + 1) % max(steps // 4, 1) == 0:
            log(f"  driver step {step + 1:4d}  loss {np.mean(losses[-50:]):.3f}")
    return driver.eval(), losses


@dataclass(frozen=True)
class DriverFeatures:
    """The frozen driver's pooled activations and predicted controls for every frame of a split."""

    layers: dict[str, np.ndarray]
    controls: np.ndarray
    """``(n, 2)`` predicted course change (degrees) and acceleration (m/s²), de-standardised."""


@torch.no_grad()
def extract_driver_features(
    driver: ControlDriver,
    data: DrivingData,
    controls: Controls,
    stats: ControlStatistics,
    batch_size: int = 64,
) -> DriverFeatures:
    driver.eval()
    layers: dict[str, list[np.ndarray]] = {}
    predicted = []
    signals, _ = _signals_and_targets(controls, stats)
    for start in range(0, len(data), batch_size):
        indices = np.arange(start, min(start + batch_size, len(data)))
        outputs = driver(data.batch(indices)["frames"], signals[start : start + len(indices)])
        predicted.append(outputs.pop("controls").numpy())
        for name, value in outputs.items():
            layers.setdefault(name, []).append(value.numpy())
    return DriverFeatures(
        {name: np.concatenate(values) for name, values in layers.items()},
        stats.restore(np.concatenate(predicted)),
    )


def driver_errors(features: DriverFeatures, controls: Controls) -> dict[str, float]:
    """Mean absolute errors in raw units, as the official BDD-X driver metrics."""
    errors = np.abs(features.controls - controls.targets())
    return {"course_mae": float(errors[:, 0].mean()), "acceleration_mae": float(errors[:, 1].mean())}
