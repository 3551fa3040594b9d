"""Plots of a benchmark report (matplotlib, from the ``bench`` extra)."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

from .report import Report


def _spread_scale(axis: Any, values: list[float], which: str = "y") -> None:
    """A log scale where one value is more than 30 times another (Tucker's M^3 core beside the rest)."""
    positive = [v for v in values if v > 0]
    if positive and max(positive) > 30 * min(positive):
        _log_axis(axis, which)


def _log_axis(axis: Any, which: str, base: int = 10) -> None:
    """A log scale whose ticks read as numbers (0.2, 0.5, 1, 2, 5, 10 ms; batch 1, 2, 4, ...), not as
    ``6x10^-1``."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    scale = axis.set_yscale if which == "y" else axis.set_xscale
    scale("log", base=base)
    side = axis.yaxis if which == "y" else axis.xaxis
    side.set_major_locator(LogLocator(base=base, subs=(1.0, 2.0, 5.0) if base == 10 else (1.0,)))
    # Batch sizes are counts, written whole (1024); latencies and sizes with a suffix (20k parameters).
    text = (lambda value, _: f"{value:.0f}") if base == 2 else (lambda value, _: _number(value))
    side.set_major_formatter(FuncFormatter(text))
    side.set_minor_locator(NullLocator())


def _number(value: float) -> str:
    """A tick as a reader writes it: 0.05, 2, 500, 20k, 3M."""
    for limit, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= limit:
            return f"{value / limit:g}{suffix}"
    return f"{value:g}"


def _legend_below(axis: Any) -> None:
    """The legend under the axes, in columns, so that it never hides a curve."""
    count = len(axis.get_legend_handles_labels()[1])
    axis.legend(
        fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2 if count > 4 else 1, frameon=False
    )


def _save(figure: Any, path: Path, report: Report, plt: Any) -> Path:
    """The figure titled with what the run measured, written to ``path``, and closed."""
    figure.suptitle(_title(report), fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(figure)
    return path


def _title(report: Report) -> str:
    """What a reader needs to know of the run: preset, dtypes, threads, machine."""
    run, machine = report.run, report.machine
    dtypes = ", ".join(dict.fromkeys(row["dtype"] for row in report.results))
    threads = sorted({int(row["threads"]) for row in report.results})
    thread_text = " and ".join(map(str, threads)) + (" thread" if threads == [1] else " threads")
    preset = run.get("preset") or "custom sizes"
    preset_text = f"preset {preset}" if run.get("preset") else preset
    cpu = machine.get("cpu", "")
    return f"{preset_text} · {dtypes} · {thread_text} · torch {machine.get('torch', '')} · {cpu}"


def _has_plain(report: Report) -> bool:
    return any(row.get("naive_median_ms") is not None for row in report.results)


def _iqr_bars(rows: list[dict[str, Any]], prefix: str = "") -> list[list[float]]:
    """Error bars of the interquartile range, drawn centred on the median (the report keeps its width)."""
    half = [(row.get(f"{prefix}iqr_ms") or 0.0) / 2 for row in rows]
    return [half, half]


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
    return {key for key in ("dtype", "threads") if len({row[key] for row in report.results}) > 1}


def _styles(colors: Any) -> Any:
    """(colour, marker) pairs: the colours in turn, a new marker each time they run out, so that more
    series than colours stay apart."""
    for marker in itertools.cycle("os^Dv"):
        for color in colors:
            yield color, marker


def _ordered_passes(report: Report) -> list[str]:
    from .runner import PASSES

    present = {row["pass"] for row in report.results}
    return [p for p in PASSES if p in present] + sorted(present - set(PASSES))


def _plot_against_batch(report: Report, folder: Path, plt: Any, colors: Any) -> Path:
    passes = _ordered_passes(report)  # forward first, then forward+backward
    varying = _varying(report)
    batches = sorted({int(row["batch"]) for row in report.results})
    one_batch = len(batches) == 1
    entries = len({_series_label(r, varying) for r in report.results}) * (2 if _has_plain(report) else 1)
    height = 4 + 0.17 * entries / 2 if not one_batch else max(2.5, 0.3 * entries + 1.5)
    figure, axes = plt.subplots(1, len(passes), figsize=(5.5 * len(passes), height), squeeze=False)
    # One colour and marker per series in every panel.
    labels = dict.fromkeys(_series_label(r, varying) for r in report.results)
    styles = dict(zip(labels, _styles(colors)))
    for axis, pass_name in zip(axes[0], passes):
        rows = [r for r in report.results if r["pass"] == pass_name]
        if one_batch:
            _latency_bars(axis, rows, varying, styles)
            axis.set_title(f"{pass_name}, batch {batches[0]}")
        else:
            _latency_lines(axis, rows, varying, styles)
            axis.set_title(pass_name)
    return _save(figure, folder / LATENCY_PLOT, report, plt)


def _latency_lines(axis: Any, rows: list[dict[str, Any]], varying: set[str], styles: dict[str, Any]) -> None:
    """Latency against batch size, one line per series, the IQR as error bars; the plain formulation
    dashed in the same colour."""
    for label in dict.fromkeys(_series_label(r, varying) for r in rows):
        color, marker = styles[label]
        points = sorted((r for r in rows if _series_label(r, varying) == label), key=lambda r: r["batch"])
        _series_with_plain(axis, points, "batch", label, color, marker)
    _log_axis(axis, "x", base=2)
    _log_axis(axis, "y")
    axis.set_xlabel("batch size")
    axis.set_ylabel("median latency (ms), bars: IQR")
    axis.grid(True, which="major", alpha=0.3)
    _legend_below(axis)


def _series_with_plain(
    axis: Any, rows: list[dict[str, Any]], x: str, label: str, color: Any, marker: str
) -> None:
    """One series' medians against ``rows[i][x]`` with their IQR, and the plain formulation's dashed in the
    same colour where it was measured."""
    for prefix, style, suffix in (
        ("", {"marker": marker}, ""),
        ("naive_", {"marker": "x", "linestyle": "--"}, " (plain)"),
    ):
        kept = [r for r in rows if r.get(f"{prefix}median_ms") is not None]
        if kept:
            axis.errorbar(
                [r[x] for r in kept], [r[f"{prefix}median_ms"] for r in kept], yerr=_iqr_bars(kept, prefix),
                color=color, label=f"{label}{suffix}", capsize=2, markersize=4, **style,
            )  # fmt: skip


def _latency_bars(axis: Any, rows: list[dict[str, Any]], varying: set[str], styles: dict[str, Any]) -> None:
    """One batch size: a bar per series (the plain formulation hatched beside it), fastest first."""
    ordered = sorted(rows, key=lambda r: r["median_ms"])
    labels, positions = [], []
    for index, row in enumerate(ordered):
        color = styles[_series_label(row, varying)][0]
        has_plain = row.get("naive_median_ms") is not None
        top = index * (2.2 if has_plain else 1.2)
        axis.barh(top, row["median_ms"], xerr=_iqr_bars([row]), color=color, capsize=2, height=0.9)
        labels.append(_series_label(row, varying))
        positions.append(top)
        if has_plain:
            axis.barh(
                top + 1, row["naive_median_ms"], xerr=_iqr_bars([row], "naive_"), color="white",
                edgecolor=color, hatch="//", capsize=2, height=0.9,
            )  # fmt: skip
            labels.append(f"{labels[-1]} (plain)")
            positions.append(top + 1)
    axis.set_yticks(positions, labels, fontsize=7)
    axis.invert_yaxis()  # the fastest at the top
    _spread_scale(axis, [r["median_ms"] for r in rows], "x")
    axis.set_xlabel("median latency (ms), bars: IQR")
    axis.grid(True, axis="x", alpha=0.3)


def _plot_against_sweep(report: Report, folder: Path, name: str, plt: Any, colors: Any) -> Path:
    figure, (latency, size) = plt.subplots(1, 2, figsize=(11, 4 + 0.17 * len(report.results) / 2))
    varying = _varying(report)
    keys = dict.fromkeys(
        (r["fusion"], r["pass"], r["batch"], r["dtype"], r["threads"]) for r in report.results
    )
    for (color, marker), key in zip(_styles(colors), keys):
        rows = [
            r for r in report.results if (r["fusion"], r["pass"], r["batch"], r["dtype"], r["threads"]) == key
        ]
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
        _series_with_plain(latency, rows, "sweep_value", label, color, marker)
    for (color, marker), fusion in zip(_styles(colors), dict.fromkeys(r["fusion"] for r in report.results)):
        first = dict.fromkeys(
            (r["sweep_value"], r["parameters"]) for r in report.results if r["fusion"] == fusion
        )
        size.plot([v for v, _ in first], [p for _, p in first], marker=marker, color=color, label=fusion)
    _spread_scale(latency, [r["median_ms"] for r in report.results])
    _spread_scale(size, [r["parameters"] for r in report.results])
    values = sorted(
        {row["sweep_value"] for row in report.results if isinstance(row.get("sweep_value"), (int, float))}
    )
    if 0 < len(values) <= 12:  # ticks at the swept values (3 inputs, not 2.75)
        for axis in (latency, size):
            axis.set_xticks(values, [f"{value:g}" for value in values])
    latency.set_xlabel(name)
    latency.set_ylabel("median latency (ms), bars: IQR")
    _legend_below(latency)
    size.set_xlabel(name)
    size.set_ylabel("parameters")
    _legend_below(size)
    from matplotlib.ticker import FuncFormatter

    for axis in (latency, size):
        axis.grid(True, which="major", alpha=0.3)
        if axis.get_yscale() == "linear":
            axis.yaxis.set_major_formatter(FuncFormatter(lambda value, _: _number(value)))
    return _save(figure, folder / sweep_plot(name), report, plt)
