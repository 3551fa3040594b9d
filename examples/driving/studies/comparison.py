"""The paper's studies on the synthetic world: the fusion table and the choice of the fused layer.

Each study trains every method over several seeds, either jointly end to end (as the paper does) or on
a frozen driver's features (``frozen=True``: one driver trained, its features cached, only the
explainers trained), and writes a Markdown table, a CSV of every run, and a plot.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..data.samples import DrivingData
from ..evaluation.metrics import FOREGROUND, driver_error, mean_average_precision
from ..evaluation.scoring import predict, score
from ..model.backbone import LAYER_NAMES
from ..model.driving import BASELINES, ModelConfig
from ..training.files import (
    write_atomically,
    write_csv_atomically,
    write_json_atomically,
    write_text_atomically,
)
from ..training.loop import RunConfig, train
from .features import (
    EXPLAINER_STEPS,
    explainer_precisions,
    frozen_driver_features,
    maps_for,
    train_explainer,
)


@dataclass(frozen=True)
class Study:
    """The runs of one study: which model configurations, how many seeds, which mode."""

    name: str
    configs: list[ModelConfig]
    seeds: Sequence[int]
    frozen: bool
    explainer_steps: int = EXPLAINER_STEPS


def run_study(
    study: Study,
    base: RunConfig,
    train_data: DrivingData,
    test_data: DrivingData,
    log: Callable[[str], None] = print,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """One row per (configuration, seed): the method's label, the seed, mAP, per-cause AP, driver error."""
    rows = []
    started = time.perf_counter()
    if study.frozen:
        train_features, test_features = frozen_driver_features(
            base, train_data, test_data, log, progress, maps_for(study.configs)
        )
        error = driver_error(test_features.outputs["trajectory"].numpy(), test_data.trajectories)
        for config in study.configs:
            for seed in study.seeds:
                if config.method == "driver":
                    rows.append(row(config, seed, None, error))
                    continue
                explainer = train_explainer(
                    config, base.preset.backbone, train_features, seed=seed, steps=study.explainer_steps
                )
                _, precisions = explainer_precisions(explainer, test_features)
                rows.append(row(config, seed, precisions, error))
                log(f"{config.label:<20} {config.layer:<7} seed {seed}: mAP {rows[-1]['map']:.2f}")
    else:
        for config in study.configs:
            for seed in study.seeds:
                trained = train(
                    replace(base, model=config, seed=seed), train_data, progress=progress, log=log
                )
                result = score(test_data, predict(trained.model, test_data))
                rows.append(row(config, seed, result.get("ap"), result["driver_error_m"]))
                log(
                    f"{config.label:<20} {config.layer:<7} seed {seed}: mAP {rows[-1]['map']:.2f}, "
                    f"driver error {result['driver_error_m']:.2f} m"
                )
    log(f"{study.name}: {len(rows)} runs in {time.perf_counter() - started:.0f} s")
    return rows


def row(config: ModelConfig, seed: int, precisions: dict[str, float] | None, error: float) -> dict[str, Any]:
    values: dict[str, Any] = {"method": config.label, "layer": config.layer, "seed": seed}
    values["map"] = mean_average_precision(precisions) if precisions else float("nan")
    for cause in FOREGROUND:
        values[cause] = precisions[cause] if precisions else float("nan")
    values["driver_error_m"] = error
    return values


def summarize(rows: list[dict[str, Any]], key: str = "method") -> list[dict[str, Any]]:
    """Mean and standard deviation over seeds of every metric, per ``key``, in first-seen order."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for values in rows:
        groups.setdefault(values[key], []).append(values)
    summary = []
    for name, group in groups.items():
        entry: dict[str, Any] = {key: name, "seeds": len(group)}
        for metric in ("map", *FOREGROUND, "driver_error_m"):
            samples = np.array([values[metric] for values in group], dtype=np.float64)
            entry[metric] = (float(np.mean(samples)), float(np.std(samples)))
        summary.append(entry)
    return summary


def markdown_table(summary: list[dict[str, Any]], key: str = "method") -> str:
    header = [key, "mAP", *FOREGROUND, "driver error (m)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for entry in summary:
        cells = [entry[key]] + [
            format_mean_std(*entry[metric]) for metric in ("map", *FOREGROUND, "driver_error_m")
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_mean_std(mean: float, std: float) -> str:
    return "n/a" if np.isnan(mean) else f"{mean:.2f} ± {std:.2f}"


def write_outputs(
    rows: list[dict[str, Any]],
    out: Path,
    name: str,
    key: str = "method",
    note: str = "",
    run: dict[str, Any] | None = None,
) -> str:
    """Write ``NAME.csv`` (every run), ``NAME.md`` (mean ± std) and ``NAME.json`` (with ``run``, the
    options that made it); return the table."""
    out.mkdir(parents=True, exist_ok=True)
    header = list(rows[0])
    write_csv_atomically(out / f"{name}.csv", header, ([row.get(k, "") for k in header] for row in rows))
    summary = summarize(rows, key)
    table = markdown_table(summary, key)
    write_text_atomically(out / f"{name}.md", (note + "\n\n" if note else "") + table + "\n")
    write_json_atomically(out / f"{name}.json", {"run": run, "runs": rows, "summary": summary})
    return table


def plot_methods(summary: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    entries = [entry for entry in summary if not np.isnan(entry["map"][0])]
    figure, axis = plt.subplots(figsize=(7, 0.4 * len(entries) + 1.2))
    names = [entry["method"] for entry in entries]
    axis.barh(names, [e["map"][0] for e in entries], xerr=[e["map"][1] for e in entries], color="tab:blue")
    axis.invert_yaxis()
    axis.set_xlabel("mAP (6 causes, %)")
    axis.set_title(title)
    figure.tight_layout()
    write_atomically(path, lambda handle: figure.savefig(handle, format="png", dpi=120))
    plt.close(figure)


def plot_layers(
    summary: list[dict[str, Any]], baseline: tuple[float, float] | None, path: Path, title: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 3.5))
    layers = [entry["layer"] for entry in summary]
    axis.errorbar(
        layers, [e["map"][0] for e in summary], yerr=[e["map"][1] for e in summary], marker="o", label="BEEF"
    )
    if baseline is not None:
        axis.axhline(baseline[0], linestyle=":", color="tab:red", label="multi-head")
    axis.set_xlabel("fused layer L")
    axis.set_ylabel("mAP (%)")
    axis.set_title(title)
    axis.legend()
    figure.tight_layout()
    write_atomically(path, lambda handle: figure.savefig(handle, format="png", dpi=120))
    plt.close(figure)


def fusion_study_configs(fusions: Sequence[str], layer: str) -> list[ModelConfig]:
    """The paper's fusion table: the baselines, then BEEF with each fusion."""
    baselines = [ModelConfig(method=method, layer=layer) for method in BASELINES]
    return baselines + [ModelConfig(method="beef", fusion=fusion, layer=layer) for fusion in fusions]


def layer_study_configs(fusion: str, layers: Sequence[str] = LAYER_NAMES) -> list[ModelConfig]:
    return [ModelConfig(method="beef", fusion=fusion, layer=layer) for layer in layers]
