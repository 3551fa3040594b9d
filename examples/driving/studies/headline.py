"""The main job's second phase: explainers fitted on the jointly trained driver, and the paper's claim.

After joint training (the paper's recipe), the driver is frozen and its outputs are computed once on the
train and test splits. BEEF's explainer and the two baselines the paper sets it against -- Multi-head
(a linear head on the driver's last feature) and an MLP on the fused layer alone -- are each fitted
from scratch on those outputs, with the same steps, batch and seed: the same driver and the same budget
for each. BEEF's fitted explainer becomes the main job's model (``--method`` may name a baseline instead: then
it comes first, and BEEF beside it).

Fitted for 3,000 steps of 64 on frozen outputs, each explainer converges, whatever the joint steps
left it at: shorter joint runs left BEEF's explainer short of training, and where the last steps left
it varied with the seed; at the main preset's 1,600 steps of 32 the joint explainer ends at most 0.53
points from the fitted one (15 runs). What still varies across seeds is what the driver has learned
(docs/driving.md has the measurements).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..data.samples import DrivingData
from ..evaluation.metrics import chance_average_precisions, mean_average_precision
from ..model.backbone import BackboneSpec
from ..model.driving import DrivingModel, Explainer, ModelConfig
from .features import (
    EXPLAINER_BATCH,
    EXPLAINER_STEPS,
    Features,
    explainer_precisions,
    extract_features,
    maps_for,
    train_explainer,
)


@dataclass(frozen=True)
class Fitted:
    """One explainer fitted on the frozen driver, and its test scores."""

    config: ModelConfig
    explainer: Explainer
    probabilities: np.ndarray
    ap: dict[str, float]
    map: float


@dataclass(frozen=True)
class Headline:
    """The second phase's results: each method fitted, the chance level and the joint model's mAP."""

    fitted: list[Fitted]
    chance_map: float
    joint_map: float
    test_features: Features
    steps: int
    batch_size: int

    @property
    def main(self) -> Fitted:
        """The main job's explainer (BEEF unless ``--method`` chose another)."""
        return self.fitted[0]


def headline_configs(config: ModelConfig) -> list[ModelConfig]:
    """The main job's explainer first, then those of BEEF (with its fusion, on its layer), Multi-head and
    the MLP on that layer that it is not: the paper's headline comparison."""
    trio = [
        ModelConfig(method="beef", fusion=config.fusion, layer=config.layer),
        ModelConfig(method="multihead"),
        ModelConfig(method="layer", layer=config.layer),
    ]
    return [config, *(other for other in trio if other.label != config.label)]


def fit_on_frozen_driver(
    model: DrivingModel,
    spec: BackboneSpec,
    train_data: DrivingData,
    test_data: DrivingData,
    *,
    seed: int,
    steps: int = EXPLAINER_STEPS,
    batch_size: int = EXPLAINER_BATCH,
    schedule: str = "constant",
    log: Callable[[str], None] = print,
) -> Headline:
    """Freeze ``model``'s driver, fit each of `headline_configs` on its outputs, score them on the test split."""
    if model.explainer is None:
        raise ValueError(f"method {model.config.method!r} has no explainer to fit on the frozen driver")
    log(f"explainer phase: the driver frozen, each explainer fitted for {steps} steps of {batch_size}")
    started = time.perf_counter()
    configs = headline_configs(model.config)
    maps = maps_for(configs)
    train_features = extract_features(model, train_data, maps=maps)
    test_features = extract_features(model, test_data, maps=maps)
    log(
        f"the frozen driver's outputs on {len(train_data) + len(test_data)} frames in {time.perf_counter() - started:.0f} s"
    )
    chance = mean_average_precision(chance_average_precisions(test_data.causes))
    joint = _scored(model.config, model.explainer, test_features)
    fitted = []
    for config in configs:
        explainer = train_explainer(
            config, spec, train_features, seed=seed, steps=steps, batch_size=batch_size, schedule=schedule
        )
        fitted.append(_scored(config, explainer, test_features))
    return Headline(fitted, chance, joint.map, test_features, steps, batch_size)


def _scored(config: ModelConfig, explainer: Explainer, test_features: Features) -> Fitted:
    probabilities, ap = explainer_precisions(explainer, test_features)
    return Fitted(config, explainer, probabilities, ap, mean_average_precision(ap))


DESCRIPTIONS = {
    "beef": "BEEF: {fusion} of the predicted trajectory and {layer}",
    "multihead": "Multi-head: a linear head on the driver's last feature",
    "multihead_blinker": "Multi-head on the driver's last feature and the blinker",
    "layer": "{layer} alone (an MLP)",
}


def method_description(config: ModelConfig) -> str:
    description = DESCRIPTIONS[config.method].format(fusion=config.fusion.upper(), layer=config.layer)
    return description + (", attention-pooled" if config.pooling == "attention" else "")


def headline_table(headline: Headline) -> str:
    """The side-by-side table the main job prints: each method's test mAP, and chance (the AP of each
    cause is in ``results.json``)."""
    width = max(len(method_description(item.config)) for item in headline.fitted) + 2
    lines = [
        "the paper's claim, on this driver: frozen after joint training, each explainer fitted from scratch",
        f"for {headline.steps} steps of {headline.batch_size} on its outputs (the same driver, budget and seed):",
        f"  {'method':<{width}}{'test mAP':>9}",
    ]
    lines += [f"  {method_description(item.config):<{width}}{_cell(item.map):>9}" for item in headline.fitted]
    lines.append(f"  {'chance':<{width}}{_cell(headline.chance_map):>9}")
    return "\n".join(lines)


def _cell(value: float) -> str:
    return "n/a" if np.isnan(value) else f"{value:.2f}"
