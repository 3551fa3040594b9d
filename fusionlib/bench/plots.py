"""Plots of a benchmark report (matplotlib, from the ``bench`` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .report import Report


def plot_report(report: Report, folder: Path, sweep: tuple[str, list[Any]] | None = None) -> list[Path]:
    """Latency against batch size per fusion and pass; with a sweep, latency and parameters against it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    passes = sorted({row["pass"] for row in report.rows})
    figure, axes = plt.subplots(1, len(passes), figsize=(5.5 * len(passes), 4), squeeze=False)
    for axis, pass_name in zip(axes[0], passes):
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
    figure.savefig(folder / "latency_vs_batch.png", dpi=120)
    written.append(folder / "latency_vs_batch.png")
    plt.close(figure)
    if sweep is not None:
        name, _ = sweep
        figure, (latency, size) = plt.subplots(1, 2, figsize=(11, 4))
        for fusion, pass_name, batch in dict.fromkeys(
            (r["fusion"], r["pass"], r["batch"]) for r in report.rows
        ):
            rows = [
                r for r in report.rows if (r["fusion"], r["pass"], r["batch"]) == (fusion, pass_name, batch)
            ]
            values = [r["sweep_value"] for r in rows]
            latency.plot(
                values, [r["median_ms"] for r in rows], marker="o", label=f"{fusion} {pass_name} b={batch}"
            )
            size.plot(values, [r["parameters"] for r in rows], marker="o", label=fusion)
        latency.set_xlabel(name)
        latency.set_ylabel("median latency (ms)")
        latency.legend(fontsize=7)
        size.set_xlabel(name)
        size.set_ylabel("parameters")
        figure.tight_layout()
        path = folder / f"cost_vs_{name}.png"
        figure.savefig(path, dpi=120)
        plt.close(figure)
        written.append(path)
    return written
