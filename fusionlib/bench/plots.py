"""Plots of a benchmark report (matplotlib, from the ``bench`` extra)."""

from __future__ import annotations

import itertools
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


LATENCY_PLOT = "latency_vs_batch.png"


def sweep_plot(name: str) -> str:
    return f"cost_vs_{name}.png"


def plot_names(sweep: tuple[str, list[Any]] | None = None, against_batch: bool = True) -> list[str]:
    """The files `plot_report` writes into its folder."""
    names = [LATENCY_PLOT] if against_batch else []
    return names + ([sweep_plot(sweep[0])] if sweep is not None else [])


def _series_label(row: dict[str, Any], varying: set[str]) -> str:
    """The fusion, with the dtype, thread count and swept value where the report has several."""
    parts = [row["fusion"]]
    if "sweep_value" in row and row.get("sweep"):
        parts.append(f"{row['sweep']}={row['sweep_value']}")
    if "dtype" in varying:
        parts.append(row["dtype"])
    if "threads" in varying:
        parts.append(f"{row['threads']}t")
    return " ".join(parts)


def _varying(report: Report) -> set[str]:
    return {key for key in ("dtype", "threads") if len({row[key] for row in report.rows}) > 1}


def _styles(colors: Any) -> Any:
    """(colour, marker) pairs: the colours in turn, a new marker each time they run out, so that more
    series than colours stay apart."""
    for marker in itertools.cycle("os^Dv"):
        for color in colors:
            yield color, marker


def _ordered_passes(report: Report) -> list[str]:
    from .runner import PASSES

    present = {row["pass"] for row in report.rows}
    return [p for p in PASSES if p in present] + sorted(present - set(PASSES))


def _plot_against_batch(report: Report, folder: Path, plt: Any, colors: Any) -> Path:
    passes = _ordered_passes(report)  # forward first, then forward+backward
    varying = _varying(report)
    figure, axes = plt.subplots(1, len(passes), figsize=(5.5 * len(passes), 4), squeeze=False)
    for axis, pass_name in zip(axes[0], passes):
        rows = [r for r in report.rows if r["pass"] == pass_name]
        series = dict.fromkeys(_series_label(r, varying) for r in rows)
        for (color, marker), label in zip(_styles(colors), series):
            points = sorted((r for r in rows if _series_label(r, varying) == label), key=lambda r: r["batch"])
            batches = [r["batch"] for r in points]
            axis.plot(batches, [r["median_ms"] for r in points], marker=marker, color=color, label=label)
            if any(r.get("naive_median_ms") is not None for r in points):
                naive = [
                    (r["batch"], r["naive_median_ms"]) for r in points if r.get("naive_median_ms") is not None
                ]
                axis.plot(*zip(*naive), linestyle="--", marker="x", color=color, label=f"{label} (plain)")
        axis.set_xscale("log", base=2)
        axis.set_yscale("log")
        axis.set_xlabel("batch size")
        axis.set_ylabel("median latency (ms)")
        axis.set_title(pass_name)
        axis.legend(fontsize=7)
    figure.tight_layout()
    path = folder / LATENCY_PLOT
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _plot_against_sweep(report: Report, folder: Path, name: str, plt: Any, colors: Any) -> Path:
    figure, (latency, size) = plt.subplots(1, 2, figsize=(11, 4))
    varying = _varying(report)
    keys = dict.fromkeys((r["fusion"], r["pass"], r["batch"], r["dtype"], r["threads"]) for r in report.rows)
    for (color, marker), key in zip(_styles(colors), keys):
        rows = [
            r for r in report.rows if (r["fusion"], r["pass"], r["batch"], r["dtype"], r["threads"]) == key
        ]
        values = [r["sweep_value"] for r in rows]
        fusion, pass_name, batch = key[:3]
        extra = "".join(
            f" {r}"
            for r in (
                rows[0]["dtype"] if "dtype" in varying else "",
                f"{rows[0]['threads']}t" if "threads" in varying else "",
            )
            if r
        )
        label = f"{fusion} {pass_name} b={batch}{extra}"
        latency.plot(values, [r["median_ms"] for r in rows], marker=marker, color=color, label=label)
        if any(r.get("naive_median_ms") is not None for r in rows):
            latency.plot(
                values,
                [r.get("naive_median_ms") for r in rows],
                linestyle="--",
                marker="x",
                color=color,
                label=f"{label} (plain)",
            )
    for (color, marker), fusion in zip(_styles(colors), dict.fromkeys(r["fusion"] for r in report.rows)):
        first = dict.fromkeys(
            (r["sweep_value"], r["parameters"]) for r in report.rows if r["fusion"] == fusion
        )
        size.plot([v for v, _ in first], [p for _, p in first], marker=marker, color=color, label=fusion)
    _spread_scale(latency, [r["median_ms"] for r in report.rows])
    _spread_scale(size, [r["parameters"] for r in report.rows])
    latency.set_xlabel(name)
    latency.set_ylabel("median latency (ms)")
    latency.legend(fontsize=7)
    size.set_xlabel(name)
    size.set_ylabel("parameters")
    size.legend(fontsize=7)
    figure.tight_layout()
    path = folder / sweep_plot(name)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
