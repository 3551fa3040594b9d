"""Plots of a benchmark report (matplotlib, from the ``bench`` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .report import Report


def _spread_scale(axis: Any, values: list[float]) -> None:
    # One fusion can cost a hundred times another (Tucker's M^3 core): a linear axis would flatten the rest.
    positive = [v for v in values if v > 0]
    if positive and max(positive) > 30 * min(positive):
        axis.set_yscale("log")


def plot_report(
    report: Report,
    folder: Path,
    sweep: tuple[str, list[Any]] | None = None,
    *,
    against_batch: bool = True,
) -> list[Path]:
    """Latency against batch size per fusion and pass (unless ``against_batch=False``); with a sweep,
    latency and parameters against the swept hyperparameter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    # tab20 reordered: its ten dark colours, then their ten light twins (more series than tab10 has).
    colors = [plt.get_cmap("tab20")(index) for index in [*range(0, 20, 2), *range(1, 20, 2)]]
    if against_batch:
        written.append(_plot_against_batch(report, folder, plt, colors))
    if sweep is not None:
        written.append(_plot_against_sweep(report, folder, sweep[0], plt, colors))
    return written


def _plot_against_batch(report: Report, folder: Path, plt: Any, colors: Any) -> Path:
    passes = sorted({row["pass"] for row in report.rows})
    figure, axes = plt.subplots(1, len(passes), figsize=(5.5 * len(passes), 4), squeeze=False)
    for axis, pass_name in zip(axes[0], passes):
        axis.set_prop_cycle(color=colors)
        series = dict.fromkeys((row["fusion"], row.get("sweep_value")) for row in report.rows)
        for fusion, value in series:
            rows = [
                r
                for r in report.rows
                if (r["fusion"], r.get("sweep_value")) == (fusion, value) and r["pass"] == pass_name
            ]
            rows = (
                [r for r in rows if r["dtype"] == rows[0]["dtype"] and r["threads"] == rows[0]["threads"]]
                if rows
                else []
            )
            label = fusion if value is None else f"{fusion} {rows[0]['sweep'] if rows else ''}={value}"
            if rows:
                axis.plot([r["batch"] for r in rows], [r["median_ms"] for r in rows], marker="o", label=label)
        axis.set_xscale("log", base=2)
        axis.set_yscale("log")
        axis.set_xlabel("batch size")
        axis.set_ylabel("median latency (ms)")
        axis.set_title(pass_name)
        axis.legend(fontsize=7)
    figure.tight_layout()
    path = folder / "latency_vs_batch.png"
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _plot_against_sweep(report: Report, folder: Path, name: str, plt: Any, colors: Any) -> Path:
    figure, (latency, size) = plt.subplots(1, 2, figsize=(11, 4))
    latency.set_prop_cycle(color=colors)
    size.set_prop_cycle(color=colors)
    for fusion, pass_name, batch in dict.fromkeys((r["fusion"], r["pass"], r["batch"]) for r in report.rows):
        rows = [r for r in report.rows if (r["fusion"], r["pass"], r["batch"]) == (fusion, pass_name, batch)]
        values = [r["sweep_value"] for r in rows]
        latency.plot(
            values, [r["median_ms"] for r in rows], marker="o", label=f"{fusion} {pass_name} b={batch}"
        )
        size.plot(values, [r["parameters"] for r in rows], marker="o", label=fusion)
    _spread_scale(latency, [r["median_ms"] for r in report.rows])
    _spread_scale(size, [r["parameters"] for r in report.rows])
    latency.set_xlabel(name)
    latency.set_ylabel("median latency (ms)")
    latency.legend(fontsize=7)
    size.set_xlabel(name)
    size.set_ylabel("parameters")
    figure.tight_layout()
    path = folder / f"cost_vs_{name}.png"
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
