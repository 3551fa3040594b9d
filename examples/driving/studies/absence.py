"""The mid-level feature absent from a fraction of the test frames: zero-filling against fusionlib's
``missing_inputs`` (``python -m examples.driving missing``).

One driver is trained and frozen; BEEF's explainer (the trajectory fused with the pooled layer-L feature)
is then trained on its features three ways, per seed:

- ``zero-filled``: trained on every feature; at test an absent feature is replaced by zeros, what code
  without support for absence does;
- ``missing_inputs``: the fusion built with ``missing_inputs=True``, trained on every feature; at test
  the absent feature is marked absent (``present=``), so the fusion uses its placeholder (still at its
  initial zeros: nothing taught it);
- ``missing_inputs + modality dropout``: the same, trained with ``modality_dropout`` so that it learns
  to do without an input.

Each is scored on the test split with the feature absent from a fraction of frames (the same frames for
every method, drawn per seed and fraction), giving mAP against that fraction.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..data.samples import DrivingData
from ..evaluation.metrics import mean_average_precision
from ..model.backbone import BackboneSpec
from ..model.driving import FusionExplainer
from ..training.files import (
    write_atomically,
    write_csv_atomically,
    write_json_atomically,
    write_text_atomically,
)
from ..training.loop import RunConfig
from .features import Features, explainer_precisions, fit_explainer, frozen_driver_features

__all__ = ["AbsenceStudy", "run_absence_study", "write_absence_outputs"]


@dataclass(frozen=True)
class AbsenceStudy:
    fusion: str
    layer: str
    seeds: Sequence[int]
    fractions: Sequence[float]
    explainer_steps: int
    modality_dropout: float

    def methods(self) -> dict[str, dict[str, Any]]:
        """Each method's name and the options of its fusion."""
        return {
            "zero-filled": {},
            "missing_inputs": {"missing_inputs": True},
            "missing_inputs + modality dropout": {
                "missing_inputs": True,
                "modality_dropout": self.modality_dropout,
            },
        }


def absent_frames(count: int, fraction: float, seed: int) -> np.ndarray:
    """Which of ``count`` test frames lack the feature: ``round(fraction * count)`` of them, drawn per seed."""
    chosen = np.zeros(count, dtype=bool)
    rng = np.random.default_rng([seed, round(fraction * 1000)])
    chosen[rng.permutation(count)[: round(fraction * count)]] = True
    return chosen


def with_absent_feature(features: Features, layer: str, absent: np.ndarray, *, marked: bool) -> Features:
    """The test features with ``layer`` absent from the ``absent`` frames: zeros there (``marked=False``),
    or NaN there and a ``present`` mask beside (``marked=True``: NaN shows that the values are never read)."""
    outputs = dict(features.outputs)
    mask = torch.from_numpy(absent)
    outputs[layer] = outputs[layer].masked_fill(mask[:, None], float("nan") if marked else 0.0)
    if marked:
        outputs["present"] = torch.stack([torch.ones_like(mask), ~mask], dim=-1)
    return Features(outputs, features.causes)


def run_absence_study(
    study: AbsenceStudy,
    base: RunConfig,
    train_data: DrivingData,
    test_data: DrivingData,
    log: Callable[[str], None] = print,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """One row per (method, seed, fraction): its test mAP and per-cause AP."""
    started = time.perf_counter()
    train_features, test_features = frozen_driver_features(base, train_data, test_data, log, progress)
    spec: BackboneSpec = base.preset.backbone
    rows = []
    for seed in study.seeds:
        for method, options in study.methods().items():
            torch.manual_seed(seed)  # the same initial weights for the three
            explainer = FusionExplainer(study.fusion, study.layer, spec.layer_dims()[study.layer], **options)
            fit_explainer(explainer, train_features, seed=seed, steps=study.explainer_steps)
            for fraction in study.fractions:
                absent = absent_frames(len(test_features), fraction, seed)
                features = with_absent_feature(test_features, study.layer, absent, marked=bool(options))
                _, precisions = explainer_precisions(explainer, features)
                rows.append(
                    {
                        "method": method,
                        "seed": seed,
                        "fraction": fraction,
                        "map": mean_average_precision(precisions),
                        **precisions,
                    }
                )
            maps = ", ".join(f"{r['map']:.2f}" for r in rows[-len(study.fractions) :])
            log(f"{method:<34} seed {seed}: mAP {maps} at absent fractions {list(study.fractions)}")
    log(f"missing: {len(rows)} evaluations in {time.perf_counter() - started:.0f} s")
    return rows


def summary_table(rows: list[dict[str, Any]], fractions: Sequence[float]) -> str:
    """Markdown: one row per method, one column per absent fraction, mean ± std of mAP over seeds."""
    header = ["method", *(f"{fraction:.0%} absent" for fraction in fractions)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method in dict.fromkeys(r["method"] for r in rows):
        cells = []
        for fraction in fractions:
            values = np.array([r["map"] for r in rows if r["method"] == method and r["fraction"] == fraction])
            cells.append(f"{values.mean():.2f} ± {values.std():.2f}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_absence_outputs(
    rows: list[dict[str, Any]], fractions: Sequence[float], out: Path, note: str, run: dict[str, Any]
) -> str:
    """``missing.csv`` (every evaluation), ``missing.md`` (the table), ``missing.json`` and ``missing.png``."""
    out.mkdir(parents=True, exist_ok=True)
    header = list(rows[0])
    write_csv_atomically(out / "missing.csv", header, ([row.get(k, "") for k in header] for row in rows))
    table = summary_table(rows, fractions)
    write_text_atomically(out / "missing.md", f"{note}\n\n{table}\n")
    write_json_atomically(out / "missing.json", {"run": run, "runs": rows})
    plot_absence(rows, fractions, out / "missing.png")
    return table


def plot_absence(rows: list[dict[str, Any]], fractions: Sequence[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 4))
    styles = [("o", "-"), ("s", "--"), ("^", "-"), ("D", ":")]  # methods that coincide stay visible
    for (marker, line), method in zip(styles * 2, dict.fromkeys(r["method"] for r in rows)):
        values = [[r["map"] for r in rows if r["method"] == method and r["fraction"] == f] for f in fractions]
        means, spreads = np.mean(values, axis=1), np.std(values, axis=1)
        percent = [100 * f for f in fractions]
        axis.errorbar(percent, means, yerr=spreads, marker=marker, linestyle=line, capsize=3, label=method)
    axis.set_xlabel("test frames without the mid-level feature (%)")
    axis.set_ylabel("test mAP (mean ± std over seeds)")
    axis.set_title("BEEF's explainer with its mid-level feature absent")
    axis.grid(alpha=0.3)
    axis.legend()
    figure.tight_layout()
    write_atomically(path, lambda handle: figure.savefig(handle, format="png", dpi=120))
    plt.close(figure)
