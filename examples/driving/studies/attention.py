"""Where the explainer looks (``python -m examples.driving attention``): BEEF's explainer with the
mid-level feature pooled by mean (the paper's) and by an attention the trajectory guides, on one frozen
driver.

The driver is a trained model's (the main job's checkpoint by default), frozen; its outputs and the
fused layer's spatial map are computed once on the train and test splits. For each seed both explainers
are fitted as the main job's explainer phase fits BEEF (its steps, batch and cosine decay), scored on the test split (mAP), and the attention is measured against the box
of each test frame's cause (`.evaluation.attention`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..data.samples import DrivingData
from ..evaluation.attention import summarize_boxes
from ..evaluation.drawings import explanation_strip
from ..evaluation.metrics import FOREGROUND, mean_average_precision
from ..model.driving import POOLINGS, DrivingModel, Explainer, ModelConfig
from ..training.files import write_csv_atomically, write_json_atomically, write_text_atomically
from ..world.labels import CAUSES
from .features import (
    EXPLAINER_BATCH,
    EXPLAINER_STEPS,
    Features,
    explainer_attention,
    explainer_precisions,
    extract_features,
    train_explainer,
)

__all__ = ["AttentionStudy", "AttentionStudyResult", "run_attention_study", "write_attention_outputs"]


@dataclass(frozen=True)
class AttentionStudy:
    """BEEF with ``fusion`` on ``layer``, pooled both ways, over ``seeds``."""

    fusion: str
    layer: str
    seeds: Sequence[int]
    steps: int = EXPLAINER_STEPS
    batch_size: int = EXPLAINER_BATCH
    schedule: str = "cosine"

    def configs(self) -> list[ModelConfig]:
        return [
            ModelConfig(method="beef", fusion=self.fusion, layer=self.layer, pooling=pooling)
            for pooling in POOLINGS
        ]


@dataclass(frozen=True)
class AttentionStudyResult:
    """One row per (pooling, seed); the first seed's attending explainer and its test predictions."""

    rows: list[dict[str, Any]]
    explainer: Explainer
    predictions: dict[str, np.ndarray]
    test_features: Features


def run_attention_study(
    study: AttentionStudy,
    model: DrivingModel,
    train_data: DrivingData,
    test_data: DrivingData,
    log: Callable[[str], None] = print,
) -> AttentionStudyResult:
    """Fit and score both explainers per seed on ``model``'s frozen driver."""
    if test_data.cause_boxes is None:
        raise ValueError(
            "the attention study measures the attention against the causes' boxes, which only the "
            "rendered world records: use --data synthetic"
        )
    started = time.perf_counter()
    maps = (study.layer,)
    train_features = extract_features(model, train_data, maps=maps)
    test_features = extract_features(model, test_data, maps=maps)
    log(f"the frozen driver's outputs and {study.layer}'s map in {time.perf_counter() - started:.0f} s")
    image = test_data.frames.shape[1:3]
    rows, first = [], None
    for seed in study.seeds:
        for config in study.configs():
            explainer = train_explainer(
                config, model.driver.backbone.spec, train_features, seed=seed, steps=study.steps,
                batch_size=study.batch_size, schedule=study.schedule,
            )  # fmt: skip
            probabilities, precisions = explainer_precisions(explainer, test_features)
            values: dict[str, Any] = {"pooling": config.pooling, "seed": seed}
            values["map"] = mean_average_precision(precisions)
            values.update({cause: precisions[cause] for cause in FOREGROUND})
            weights = explainer_attention(explainer, test_features)
            if weights is not None:
                boxes = summarize_boxes(weights, test_data.cause_boxes, test_data.causes, image)
                values.update({f"box_{key}": value for key, value in boxes["all"].items()})
                values["box_by_cause"] = boxes
                if first is None:
                    predictions = {
                        "trajectories": test_features.outputs["trajectory"].numpy(),
                        "probabilities": probabilities,
                        "attention": weights,
                    }
                    first = (explainer, predictions)
            rows.append(values)
            log(f"{config.label:<26} seed {seed}: mAP {values['map']:.2f}" + _box_text(values))
    log(f"attention: {len(rows)} explainers in {time.perf_counter() - started:.0f} s")
    assert first is not None
    return AttentionStudyResult(rows, first[0], first[1], test_features)


BOX_MEASURES = {
    "mass": "attention in the box (%)",
    "share": "uniform (%)",
    "average_mass": "its average map (%)",
    "hit": "top cell on the box (%)",
    "chance": "chance (%)",
    "average_hit": "the average map's (%)",
}
"""The measures of `.evaluation.attention.summarize_boxes` and their columns in the tables."""


def _box_text(values: dict[str, Any]) -> str:
    if "box_mass" not in values:
        return ""
    return (
        f", attention in the cause's box {values['box_mass']:.1f}% (uniform {values['box_share']:.1f}%, "
        f"its average map {values['box_average_mass']:.1f}%), top cell on it {values['box_hit']:.1f}% "
        f"(chance {values['box_chance']:.1f}%, the average map's {values['box_average_hit']:.1f}%)"
    )


def summary_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: per pooling, mAP and the box measures, mean ± std over seeds."""
    columns = {"map": "test mAP", **{f"box_{key}": name for key, name in BOX_MEASURES.items()}}
    lines = ["| pooling | " + " | ".join(columns.values()) + " |", "|" + "---|" * (len(columns) + 1)]
    for pooling in dict.fromkeys(row["pooling"] for row in rows):
        group = [row for row in rows if row["pooling"] == pooling]
        cells = []
        for key in columns:
            values = np.array([row[key] for row in group if key in row], np.float64)
            cells.append(f"{values.mean():.2f} ± {values.std():.2f}" if len(values) else "n/a")
        lines.append(f"| {pooling} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cause_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: per cause, the attending explainer's box measures, mean over seeds."""
    attending = [row for row in rows if "box_by_cause" in row]
    names = list(attending[0]["box_by_cause"])
    lines = [
        "| cause | frames in view | " + " | ".join(BOX_MEASURES.values()) + " |",
        "|" + "---|" * (len(BOX_MEASURES) + 2),
    ]
    for name in names:
        entries = [row["box_by_cause"][name] for row in attending if name in row["box_by_cause"]]
        means = [np.mean([entry[key] for entry in entries]) for key in BOX_MEASURES]
        lines.append(f"| {name} | {entries[0]['frames']} | " + " | ".join(f"{m:.1f}" for m in means) + " |")
    return "\n".join(lines)


def write_attention_outputs(
    result: AttentionStudyResult, test_data: DrivingData, out: Path, note: str, run: dict[str, Any]
) -> str:
    """``attention.csv`` (every explainer), ``attention.md`` (the tables), ``attention.json`` and
    ``attention.png`` (the first seed's attention on a frame of each cause); return the tables."""
    out.mkdir(parents=True, exist_ok=True)
    flat = [{key: value for key, value in row.items() if key != "box_by_cause"} for row in result.rows]
    header = list(dict.fromkeys(key for row in flat for key in row))
    write_csv_atomically(out / "attention.csv", header, ([row.get(k, "") for k in header] for row in flat))
    tables = f"{summary_table(result.rows)}\n\nBy cause (the attending explainer, mean over seeds):\n\n"
    tables += cause_table(result.rows)
    write_text_atomically(out / "attention.md", f"{note}\n\n{tables}\n")
    write_json_atomically(out / "attention.json", {"run": run, "runs": result.rows})
    frames = frames_in_view(test_data)
    explanation_strip(test_data, frames, result.predictions, out / "attention.png")
    return tables


def frames_in_view(data: DrivingData) -> np.ndarray:
    """For each cause, the middle one of the frames that show its object (`.DrivingData.cause_boxes`)."""
    assert data.cause_boxes is not None
    in_view = np.isfinite(data.cause_boxes).all(-1)
    chosen = []
    for cause in range(1, len(CAUSES)):
        frames = np.flatnonzero((data.causes == cause) & in_view)
        if len(frames):
            chosen.append(int(frames[len(frames) // 2]))
    return np.array(chosen, np.int64)
