"""The measurements behind the docs' "Choosing a fusion" page: one table and four plots.

The table: every fusion at two typical sizes (the BEEF explanation module, (26, 256) -> 7, at batch 1
and 64; the BLOCK paper's VQA scale, (2400, 2048) -> 3000, at batch 64), forward and forward + backward,
one thread. The plots: latency and parameters as batch, ``mm_dim``, ``chunks`` and ``rank`` grow, at the
BEEF sizes. Everything is one ``fusionlib.bench`` process, so the numbers compare with each other.

    python benchmarks/choosing.py --out docs/choosing     # about 4 minutes on 2 cores
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from scaling import sweep

from fusionlib import get_fusion_class, list_fusions
from fusionlib.bench import PRESETS, Report, run_benchmark
from fusionlib.bench.plots import plot_report

FUSIONS = tuple(list_fusions())  # every registered fusion, the ones added later included
# Sizes and settings of each sweep: (hyperparameter, values, fusions it applies to).
SWEEPS: tuple[tuple[str, list[int], tuple[str, ...]], ...] = (
    ("mm_dim", [64, 128, 256, 512], ("block", "block_tucker", "mutan", "tucker", "mlb", "mfb", "mfh", "linear_sum")),
    ("chunks", [1, 2, 5, 10, 20], ("block", "block_tucker")),
    ("rank", [1, 5, 10, 20], ("block", "mutan")),
)  # fmt: skip


def _cell(rows: list[dict[str, Any]], fusion: str, preset: str, batch: int, pass_name: str) -> str:
    found = [
        r
        for r in rows
        if (r["fusion"], r["preset"], r["batch"], r["pass"]) == (fusion, preset, batch, pass_name)
    ]
    return f"{found[0]['median_ms']:.3g}" if found else "n/a"


def not_built(fusion: str) -> str:
    """The VQA cell of a fusion that cannot run there: its closed-form count, not built."""
    vqa = PRESETS["vqa"]
    count = get_fusion_class(fusion).num_parameters(
        vqa.input_dims, vqa.output_dim_for(fusion), **vqa.hyperparameters(fusion)
    )
    return f"{count / 1e9:.1f} billion (not built)" if count >= 1e9 else f"{count:,} (not built)"


def table(beef: Report, vqa: Report) -> str:
    """Markdown: parameters, forward MFLOP per row, and median latencies (ms) per fusion."""
    rows = beef.results + vqa.results
    lines = [
        "| fusion | parameters, BEEF | parameters, VQA | MFLOP per row, BEEF | MFLOP per row, VQA | "
        "forward, BEEF b=1 | forward, BEEF b=64 | fwd+bwd, BEEF b=64 | forward, VQA b=64 | fwd+bwd, VQA b=64 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    absent = []
    for fusion in FUSIONS:
        small = next((r for r in beef.results if r["fusion"] == fusion), None)
        if small is None:
            absent.append(f"[{fusion}](fusions/{fusion}.md): {PRESETS['beef'].unsupported[fusion]}.")
            continue
        large = next((r for r in vqa.results if r["fusion"] == fusion), None)
        cells = [
            f"[{fusion}](fusions/{fusion}.md)",
            f"{small['parameters']:,}",
            f"{large['parameters']:,}" if large else not_built(fusion),
            f"{small['gflop'] * 1e3 / small['batch']:.3g}",
            f"{large['gflop'] * 1e3 / large['batch']:.4g}" if large else "n/a",
            _cell(rows, fusion, "beef", 1, "forward"),
            _cell(rows, fusion, "beef", 64, "forward"),
            _cell(rows, fusion, "beef", 64, "forward+backward"),
            _cell(rows, fusion, "vqa", 64, "forward"),
            _cell(rows, fusion, "vqa", 64, "forward+backward"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if absent:
        lines += ["", "Not in the table, as its output cannot be the preset's: " + " ".join(absent)]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmark-results/choosing"))
    parser.add_argument("--min-run-time", type=float, default=1.0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    common = {
        "threads": [1],
        "passes": ["forward", "forward+backward"],
        "min_run_time": args.min_run_time,
        "progress": False,
    }
    beef = run_benchmark(list(FUSIONS), preset="beef", batches=[1, 64], **common)
    vqa = run_benchmark(
        list(PRESETS["vqa"].settings), preset="vqa", batches=[64], measure_peak=False, **common
    )
    beef.write_json(args.out / "beef.json")
    vqa.write_json(args.out / "vqa.json")
    (args.out / "table.md").write_text(table(beef, vqa))

    batches = run_benchmark(
        list(FUSIONS), preset="beef", batches=[1, 4, 16, 64, 256, 1024], threads=[1], passes=["forward"],
        min_run_time=args.min_run_time / 3, measure_peak=False, progress=False,
    )  # fmt: skip
    batches.write_json(args.out / "batch.json")
    plot_report(batches, args.out / "batch")
    for name, values, fusions in SWEEPS:
        parts = [
            sweep(
                name, values, [fusion], PRESETS["beef"].hyperparameters(fusion), 64, args.min_run_time / 3,
                compare_naive=False, passes=("forward",),
            )
            for fusion in fusions
        ]  # fmt: skip
        report = Report(parts[0].machine, {}, [row for part in parts for row in part.results])
        report.write_json(args.out / f"{name}.json")
        plot_report(report, args.out / name, sweep=(name, values), against_batch=False)
    (args.out / "machine.md").write_text("".join(f"- {line}\n" for line in beef.header().splitlines()))
    print(beef.header())
    print(table(beef, vqa))


if __name__ == "__main__":
    main()
