"""Measure fusionlib against the performance targets, side by side with the reference formulations.

Every ratio is (reference time) / (fusionlib time) measured in this one run, on this machine, one thread
unless noted. Prints each target with its measured ratios and whether it is met, and writes every row to
``--out`` (JSON with the machine description, CSV, and a Markdown summary).

    python benchmarks/targets.py --out docs/benchmarks      # about 10 minutes on 2 cores
    python benchmarks/targets.py --quick                    # fewer cases, about 3 minutes
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

from fusionlib.bench import Case, Report, describe_machine, gemm_peak, get_preset, has_amx
from fusionlib.bench.runner import run_case

MATMUL_FUSIONS = ("mlb", "mfb", "mfh", "mutan", "cat_mlp", "linear_sum", "tucker", "block_tucker", "block")


def case(
    fusion: str,
    preset: str,
    batch: int,
    pass_name: str,
    dtype: str = "float32",
    threads: int = 1,
    **changes: Any,
) -> Case:
    settings = get_preset(preset)
    hyperparameters = {**settings.hyperparameters(fusion), **changes}
    return Case(
        fusion,
        settings.input_dims,
        settings.output_dim,
        hyperparameters,
        batch,
        dtype,
        pass_name,
        "auto",
        threads,
        preset,
    )


def custom(fusion: str, dims: tuple[int, int], out: int, batch: int, pass_name: str, **hp: Any) -> Case:
    return Case(fusion, dims, out, hp, batch, "float32", pass_name, "auto", 1, "custom")


def measure(
    cases: list[Case], peaks: dict[tuple[str, int], float], min_run_time: float, naive: bool = True
) -> list[dict[str, Any]]:
    rows = []
    for item in cases:
        started = time.perf_counter()
        row = run_case(item, compare_naive=naive, min_run_time=min_run_time, peaks=peaks)
        rows.append(row)
        ratio = f"{row['speedup']:.2f}x" if "speedup" in row else ""
        print(f"  {item.fusion:<12} {item.preset:<6} b={item.batch:<4} {item.pass_name:<8} {item.dtype:<8} "
              f"{row['median_ms']:9.3f} ms {ratio:>8}  ({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
    return rows


def bfloat16_error(item: Case) -> float:
    """Largest difference between the bfloat16 and the float32 outputs of one fusion, relative to the
    float32 output's largest magnitude."""
    from fusionlib import create

    torch.manual_seed(0)
    fusion = create(item.fusion, item.input_dims, item.output_dim, **item.hyperparameters).eval()
    inputs = [torch.randn(item.batch, dim) for dim in item.input_dims]
    with torch.inference_mode():
        exact = fusion(*inputs)
        rounded = fusion.to(torch.bfloat16)(*(x.bfloat16() for x in inputs)).float()
    return float((rounded - exact).abs().max() / exact.abs().max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmark-results"))
    parser.add_argument(
        "--quick", action="store_true", help="fewer batch sizes and a shorter timing per case"
    )
    parser.add_argument("--min-run-time", type=float, default=0.3)
    args = parser.parse_args()
    torch.manual_seed(0)
    min_run_time = 0.1 if args.quick else args.min_run_time
    small = (1, 16) if args.quick else (1, 4, 12, 16)
    peaks = {("float32", 1): gemm_peak(torch.float32, 1), ("bfloat16", 1): gemm_peak(torch.bfloat16, 1)}
    print(
        f"GEMM peak, 1 thread: float32 {peaks[('float32', 1)]:.0f} GFLOP/s, bfloat16 {peaks[('bfloat16', 1)]:.0f} GFLOP/s"
    )
    sections: dict[str, list[dict[str, Any]]] = {}

    print("1. Block and BlockTucker against the per-chunk formulation, batch <= 16 (target >= 2x)")
    sections["chunked"] = measure(
        [case(f, p, b, s) for f in ("block", "block_tucker") for p in ("beef", "vqa") for b in small for s in ("forward", "forward+backward")],
        peaks, min_run_time,
    )  # fmt: skip

    print("2. Full cores, forward + backward, inputs requiring grad (target >= 10x Tucker, >= 5x Bilinear)")
    sections["full_core"] = measure(
        [case("tucker", "vqa", b, "forward+backward") for b in ((256,) if args.quick else (256, 512))]
        + [custom("bilinear", (64, 256), 64, 256, "forward+backward")],
        peaks, min(min_run_time, 0.1),
    )  # fmt: skip

    print("3. Every fusion at both presets (target: never below 0.95x)")
    batches = (1, 256) if args.quick else (1, 16, 256)
    everything = [
        case(f, p, b, s)
        for p in ("beef", "vqa")
        for f in get_preset(p).settings
        for b in batches
        for s in ("forward", "forward+backward")
    ]
    sections["all"] = measure(
        [
            c
            for c in everything
            if not (c.fusion == "tucker" and c.preset == "vqa" and c.pass_name == "forward+backward")
        ],
        peaks,
        min_run_time,
    )

    print("4. Fraction of the GEMM peak, forward, vqa preset, batch 512 (target >= 80%)")
    sections["peak"] = measure(
        [case(f, "vqa", 512, "forward") for f in MATMUL_FUSIONS], peaks, min_run_time, naive=False
    )

    print(
        f"5. bfloat16 against float32, forward, vqa preset, batch 512 (AMX: {'yes' if has_amx() else 'no'}; target >= 3x)"
    )
    sections["bf16"] = measure(
        [case(f, "vqa", 512, "forward", dtype="bfloat16") for f in MATMUL_FUSIONS],
        peaks,
        min_run_time,
        naive=False,
    )
    for row, item in zip(sections["bf16"], [case(f, "vqa", 64, "forward") for f in MATMUL_FUSIONS]):
        row["bf16_vs_fp32_error"] = bfloat16_error(item)

    args.out.mkdir(parents=True, exist_ok=True)
    report = Report(
        describe_machine(),
        {f"{d}@{t}t": v for (d, t), v in peaks.items()},
        [r for rows in sections.values() for r in rows],
    )
    report.write_json(args.out / "targets.json")
    report.write_csv(args.out / "targets.csv")
    (args.out / "targets.md").write_text(summary(sections, report))
    print(summary(sections, report))
    (args.out / "targets-sections.json").write_text(json.dumps(sections, indent=1))


def summary(sections: dict[str, list[dict[str, Any]]], report: Report) -> str:
    lines = [report.header(), ""]

    def ratios(rows: list[dict[str, Any]]) -> str:
        return ", ".join(
            f"{r['fusion']} {r['preset']} b{r['batch']} {r['pass'][:3]} {r['speedup']:.2f}x" for r in rows
        )

    chunked = sections["chunked"]
    worst = min(chunked, key=lambda r: r["speedup"])
    lines.append(f"1. chunked fusions at batch <= 16: min {worst['speedup']:.2f}x ({worst['fusion']} {worst['preset']} b{worst['batch']} {worst['pass']}), "
                 f"{'met' if worst['speedup'] >= 2 else 'MISSED'} (>= 2x); all: {ratios(chunked)}")  # fmt: skip
    for row in sections["full_core"]:
        goal = 10 if row["fusion"] == "tucker" else 5
        memory = row["peak_mb"] / row["naive_peak_mb"] if row.get("naive_peak_mb") else float("nan")
        lines.append(f"2. {row['fusion']} b{row['batch']} forward+backward: {row['speedup']:.1f}x ({'met' if row['speedup'] >= goal else 'MISSED'} >= {goal}x), "
                     f"peak memory {row['peak_mb']:.1f} MB vs reference {row['naive_peak_mb']:.1f} MB ({memory:.2f}x)")  # fmt: skip
    slow = [r for r in sections["all"] if r["speedup"] < 0.95]
    lines.append(
        f"3. never slower: {len(sections['all'])} cases, {len(slow)} below 0.95x"
        + (f": {ratios(slow)}" if slow else "")
    )
    worse_memory = [
        r
        for r in sections["all"] + sections["chunked"]
        if r.get("saved_mb") is not None and r["saved_mb"] > r["naive_saved_mb"] * 1.001 + 1e-3
    ]
    lines.append(
        f"6. saved-for-backward memory larger than the reference's: {len(worse_memory)} cases"
        + (
            ": "
            + ", ".join(
                f"{r['fusion']} {r['preset']} b{r['batch']} {r['saved_mb']:.2f} vs {r['naive_saved_mb']:.2f} MB"
                for r in worse_memory
            )
            if worse_memory
            else ""
        )
    )
    for row in sections["peak"]:
        lines.append(
            f"4. {row['fusion']} forward b512 vqa: {row['gflops_per_s']:.0f} GFLOP/s = {row['peak_fraction']:.0%} of peak ({'met' if row['peak_fraction'] >= 0.8 else 'MISSED'})"
        )
    fp32 = {r["fusion"]: r for r in sections["peak"]}
    for row in sections["bf16"]:
        ratio = fp32[row["fusion"]]["median_ms"] / row["median_ms"]
        lines.append(f"5. {row['fusion']} bf16 forward b512 vqa: {ratio:.2f}x float32 ({'met' if ratio >= 3 else 'MISSED'}), "
                     f"output vs float32: {row['bf16_vs_fp32_error']:.3g} of the largest output")  # fmt: skip
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
