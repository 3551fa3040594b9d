"""Scaling studies of fusion cost: over batch size, mm_dim, chunks, rank and the number of inputs.

Each study is one ``fusionlib.bench`` run (fusionlib and, with ``--compare-naive``, the reference
formulation side by side), written as JSON, CSV, a Markdown table and plots into ``--out``.

    python benchmarks/scaling.py --out docs/benchmarks/scaling      # about 1.5 minutes on 2 cores
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fusionlib.bench import Report, run_benchmark
from fusionlib.bench.plots import plot_report

FIELDS = (
    "fusion",
    "sweep_value",
    "batch",
    "pass",
    "parameters",
    "gflop",
    "median_ms",
    "gflops_per_s",
    "speedup",
    "saved_mb",
)


def markdown(report: Report, title: str) -> str:
    present = [f for f in FIELDS if any(row.get(f) is not None for row in report.results)]
    lines = [f"### {title}", "", "| " + " | ".join(present) + " |", "|" + "---|" * len(present)]
    for row in report.results:
        cells = []
        for field in present:
            value = row.get(field)
            cells.append(
                ""
                if value is None
                else f"{value:.3f}"
                if isinstance(value, float)
                else f"{value:,}"
                if isinstance(value, int) and not isinstance(value, bool)
                else str(value)
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def sweep(
    name: str,
    values: list[Any],
    fusions: list[str],
    base: dict[str, Any],
    batch: int,
    min_run_time: float,
    *,
    compare_naive: bool = True,
    passes: tuple[str, ...] = ("forward", "forward+backward"),
) -> Report:
    """One run per value of hyperparameter ``name`` at the BEEF sizes, rows tagged with the value."""
    report = None
    for value in values:
        part = run_benchmark(
            fusions, preset=None, input_dims=(26, 256), output_dim=7, batches=[batch], hyperparameters={**base, name: value},
            passes=list(passes), compare_naive=compare_naive, min_run_time=min_run_time, measure_peak=False, progress=False,
        )  # fmt: skip
        for row in part.results:
            row["sweep"], row["sweep_value"] = name, value
        report = (
            part if report is None else Report(report.machine, report.peaks, report.results + part.results)
        )
    assert report is not None
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmark-results/scaling"))
    parser.add_argument("--min-run-time", type=float, default=0.2)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    studies: list[tuple[str, Report]] = []
    batch = run_benchmark(
        ["block", "block_tucker", "mutan", "mlb", "mfb", "bilinear"], preset="beef", batches=[1, 4, 16, 64, 256, 1024],
        compare_naive=True, min_run_time=args.min_run_time, progress=False,
    )  # fmt: skip
    studies.append(("batch size (beef preset)", batch))
    block = {"chunks": 5, "rank": 5, "pos_norm": "after_cat"}
    studies.append(
        (
            "mm_dim (block, batch 16)",
            sweep("mm_dim", [64, 128, 256, 512, 1024], ["block"], block, 16, args.min_run_time),
        )
    )
    studies.append(
        (
            "chunks (block, mm_dim 256, batch 16)",
            sweep("chunks", [1, 2, 5, 10, 20], ["block"], {**block, "mm_dim": 256}, 16, args.min_run_time),
        )
    )
    studies.append(
        (
            "rank (block, mm_dim 256, batch 16)",
            sweep("rank", [1, 5, 10, 20], ["block"], {**block, "mm_dim": 256}, 16, args.min_run_time),
        )
    )
    inputs = []
    for count in (2, 3, 4):
        part = run_benchmark(
            ["block", "mlb", "mutan"], preset=None, input_dims=(26, 256, 128, 64)[:count], output_dim=7, batches=[16],
            hyperparameters={"mm_dim": 256}, compare_naive=True, min_run_time=args.min_run_time, measure_peak=False, progress=False,
        )  # fmt: skip
        for row in part.results:
            row["sweep"], row["sweep_value"] = "inputs", count
        inputs.append(part)
    studies.append(
        (
            "number of inputs (mm_dim 256, batch 16)",
            Report(inputs[0].machine, {}, [r for p in inputs for r in p.results]),
        )
    )
    text = [batch.header(), ""]
    for index, (title, report) in enumerate(studies):
        slug = f"study{index}"
        report.write_json(args.out / f"{slug}.json")
        report.write_csv(args.out / f"{slug}.csv")
        name = report.results[0].get("sweep")
        plot_report(report, args.out / slug, sweep=(name, []) if name else None)
        text.append(markdown(report, title))
    (args.out / "scaling.md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
