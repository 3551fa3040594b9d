"""Measure fusionlib against its performance targets, side by side with each fusion's plain formulation.

Every ratio is (plain formulation's time) / (fusionlib's time), both measured in this one run, in
alternating rounds, on this machine, one thread, float32 unless noted. The targets (issue 12):

1. never slower: every fusion at the ``beef`` and ``vqa`` presets, batch 1, 16, 256 (and 512 at ``vqa``),
   forward (inference) and training step: no ratio below 0.95x; per-call overhead at batch 1 <= 3 us;
2. BLOCK: >= 1.4x for the training step at batch <= 16, >= 1.0x at every batch up to 512;
3. every fusion whose FLOPs are matrix multiplies: training step at ``vqa`` batch 512 >= 70 % of the GEMM peak;
4. Tucker and BlockTucker forward at large batch: at least as fast as torch's bilinear kernel (>= 1.0x);
5. ``torch.compile``'s gains: ``benchmarks/compiled.py``, a separate run (compilation is minutes).

Also measured, as earlier targets: bfloat16 against float32 at ``vqa`` batch 512, and the memory saved for
backward against the plain formulation's. Beside each training ratio: the minor page faults per step of
both, under the default allocator (freshly allocated memory the kernel zero-fills on first touch, which
users pay and a benchmark with a tuned allocator hides). Prints each target with its cases and whether it is met, and
writes ``targets.json`` (with the machine), ``targets.csv`` and ``targets.md`` (the tables that
docs/benchmarks.md includes) into ``--out``.

    python benchmarks/targets.py --out DIR        # 14-15 minutes on 2 cores
    python benchmarks/targets.py --quick --out DIR  # fewer batches, shorter timings: about 5 minutes
    python benchmarks/targets.py --presets beef --batches 1 16 --out DIR  # the BEEF sizes at batch 1 and 16
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import bounds  # benchmarks/bounds.py, beside this script
import torch
from bounds import case_for as case

from fusionlib import create
from fusionlib.bench import Case, Report, describe_machine, gemm_peak, get_preset, has_amx
from fusionlib.bench.reference import reference_for
from fusionlib.bench.runner import FORWARD_BACKWARD, run_case

PASSES = ("forward", FORWARD_BACKWARD)
# The fusions at the vqa preset whose FLOPs are matrix multiplies (MCB's are FFTs).
MATMUL_FUSIONS = (
    "mlb",
    "mfb",
    "mfh",
    "mutan",
    "cat_mlp",
    "linear_sum",
    "lmf",
    "gmu",
    "film",
    "tucker",
    "block_tucker",
    "block",
)
NEVER_SLOWER = 0.95
OVERHEAD_US = 3.0
BLOCK_SMALL_BATCH = 1.4
PEAK_FRACTION = 0.70
# The plain formulation of Tucker trains through nn.Bilinear, whose backward takes about 8 s a call at vqa
# batch 256 (fusionlib is 19x faster there): batch 512 would add minutes for a ratio that is not close.
SKIPPED = {("tucker", "vqa", 512, FORWARD_BACKWARD): "nn.Bilinear's backward takes ~16 s a call"}


def measure(
    cases: list[Case], peaks: dict[tuple[str, int], float], min_run_time: float, naive: bool = True
) -> list[dict[str, Any]]:
    rows = []
    for item in cases:
        started = time.perf_counter()
        row = run_case(item, compare_naive=naive, min_run_time=min_run_time, peaks=peaks)
        if (
            naive
            and item.pass_name == FORWARD_BACKWARD
            and max(row["median_ms"], row["naive_median_ms"]) < 1000
        ):
            # Under the default allocator, which is what users run: fresh pages the kernel zero-fills
            # (not where a step takes a second or more: nn.Bilinear's backward at vqa, 8 s a step).
            fusion = bounds.fusion_for(item)
            row["page_faults_per_step"] = bounds.page_faults_per_step(fusion, item, steps=2)
            row["plain_page_faults_per_step"] = bounds.page_faults_per_step(
                reference_for(fusion), item, steps=2
            )
        rows.append(row)
        ratio = f"{row['speedup']:.2f}x" if "speedup" in row else f"{row['peak_fraction']:.0%} of peak"
        print(f"  {item.fusion:<12} {item.preset:<5} b={item.batch:<4} {item.pass_name:<16} {item.dtype:<8} "
              f"{row['median_ms']:9.3f} ms {ratio:>12}  ({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
    return rows


@dataclass
class Section:
    """One target: its title, its rows, and which rows miss it."""

    title: str
    rows: list[dict[str, Any]]
    missed: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    bounds: list[dict[str, Any]] = field(default_factory=list)
    """Measurements of what bounds the target's cases (`benchmarks/bounds.py`), where the run takes them."""

    @property
    def verdict(self) -> str:
        if not self.rows:
            return "not measured in this run"
        return "met" if not self.missed else f"missed in {len(self.missed)} of {len(self.rows)} cases"


def bfloat16_error(item: Case) -> float:
    """Largest difference between the bfloat16 and the float32 outputs of one fusion, relative to the
    float32 output's largest magnitude."""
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
    parser.add_argument(
        "--overwrite", action="store_true", help="replace the results of an earlier run in --out"
    )
    parser.add_argument(
        "--fusions",
        nargs="+",
        help="registry names to measure (default: every fusion; target 2 runs if block is one)",
    )
    parser.add_argument(
        "--presets",
        nargs="+",
        choices=("beef", "vqa"),
        default=("beef", "vqa"),
        help="presets to measure (targets 3 and E run at vqa only)",
    )
    parser.add_argument(
        "--batches", nargs="+", type=int, help="batch sizes for targets 1 and 2 (default: by preset)"
    )
    args = parser.parse_args()
    outputs = [args.out / f"targets.{suffix}" for suffix in ("json", "csv", "md")]
    if not args.overwrite and any(path.exists() for path in outputs):
        parser.error(f"{args.out} holds an earlier run's targets: pass another --out, or --overwrite")
    torch.manual_seed(0)
    min_run_time = 0.1 if args.quick else args.min_run_time
    batches = (
        {"beef": (1, 256), "vqa": (1, 512)}
        if args.quick
        else {"beef": (1, 16, 256), "vqa": (1, 16, 256, 512)}
    )
    block_batches = (1, 16, 512) if args.quick else (1, 4, 16, 64, 256, 512)
    if args.batches:
        batches = {preset: tuple(args.batches) for preset in batches}
        block_batches = tuple(args.batches)
    batches = {preset: bs for preset, bs in batches.items() if preset in args.presets}
    vqa = "vqa" in args.presets
    peaks = {(dtype, 1): gemm_peak(getattr(torch, dtype), 1) for dtype in ("float32", "bfloat16")}
    print(f"GEMM peak, 1 thread: float32 {peaks[('float32', 1)]:.0f} GFLOP/s, bfloat16 {peaks[('bfloat16', 1)]:.0f} GFLOP/s")  # fmt: skip
    started = time.perf_counter()

    print(f"1. Every fusion against its plain formulation (target: none below {NEVER_SLOWER}x)")

    def chosen(names: Any) -> list[str]:
        return [name for name in names if args.fusions is None or name in args.fusions]

    wanted = [
        case(f, p, b, s)
        for p, bs in batches.items()
        for f in chosen(get_preset(p).settings)
        for b in bs
        for s in PASSES
    ]

    def key(c: Case) -> tuple[str, str, int, str]:
        return c.fusion, c.preset, c.batch, c.pass_name

    skipped = [(c, SKIPPED[key(c)]) for c in wanted if key(c) in SKIPPED]
    everything = measure([c for c in wanted if key(c) not in SKIPPED], peaks, min_run_time)
    # One measurement below the line can be the machine (a call of 30 us moves by 10 % between rounds):
    # each such case is measured again at once, and misses when it is below the line both times.
    below = [r for r in everything if r["speedup"] < NEVER_SLOWER]
    print(f"1r. The {len(below)} cases below {NEVER_SLOWER}x, measured again")
    again = measure(
        [case(r["fusion"], r["preset"], r["batch"], r["pass"]) for r in below], peaks, min_run_time
    )
    for row, repeat in zip(below, again):
        row["repeat_speedup"] = repeat["speedup"]
    never_slower = Section(
        f"1. Never slower than the plain formulation (target: no case below {NEVER_SLOWER}x, measured twice)",
        everything,
        [r for r in below if r["repeat_speedup"] < NEVER_SLOWER],
        [f"not measured: {c.fusion} {c.preset} batch {c.batch} {c.pass_name} ({why})" for c, why in skipped]
        + [f"{len(below)} cases were below {NEVER_SLOWER}x when first measured; each was measured again "
           "at once, and is missed when it was below again (the table gives both ratios)"],
    )  # fmt: skip
    overhead = [r for r in everything if r["preset"] == "beef" and r["batch"] == 1 and r["pass"] == "forward"]
    overhead_section = Section(
        f"1b. Per-call overhead at batch 1 (fusionlib's time minus the plain formulation's, `beef`, forward; target <= {OVERHEAD_US:.0f} us)",
        overhead,
        [r for r in overhead if (r["median_ms"] - r["naive_median_ms"]) * 1e3 > OVERHEAD_US],
    )

    print("1b. Resolution: each plain formulation against a copy of itself, timed as a case (A/A)")
    for row in overhead:
        row["noise_floor_us"] = bounds.noise_floor(case(row["fusion"], "beef", 1, "forward"), min_run_time)
        print(f"  {row['fusion']:<12} {row['noise_floor_us']:+.1f} us", flush=True)

    print(f"2. Block against the per-chunk formulation (target: >= {BLOCK_SMALL_BATCH}x training at batch <= 16, >= 1.0x to 512)")  # fmt: skip
    block_rows = measure([case("block", p, b, s) for p in args.presets for b in block_batches for s in PASSES if chosen(["block"])], peaks, min_run_time)  # fmt: skip

    def block_goal(row: dict[str, Any]) -> float:
        return BLOCK_SMALL_BATCH if row["batch"] <= 16 and row["pass"] == FORWARD_BACKWARD else 1.0

    block = Section(
        f"2. BLOCK (target: >= {BLOCK_SMALL_BATCH}x training step at batch <= 16, >= 1.0x everywhere up to 512)",
        block_rows,
        [r for r in block_rows if r["speedup"] < block_goal(r)],
    )

    print("2b. What bounds BLOCK's training step at batch 1 and 16: compiled, profiled, allocator kept")
    block_limits = []
    for row in block_rows:
        if row["pass"] == FORWARD_BACKWARD and row["batch"] in (1, 16):
            item = case("block", row["preset"], row["batch"], FORWARD_BACKWARD)
            fusion = bounds.fusion_for(item)
            limit = {"preset": row["preset"], "batch": row["batch"], "speedup": row["speedup"]}
            limit.update(bounds.step_profile(fusion, item, row["gflop"] * 1e9))
            limit["plain_page_faults_per_step"] = bounds.page_faults_per_step(reference_for(fusion), item)
            limit.update(bounds.compiled_against_plain(item, min_run_time))
            limit["allocator_kept"] = bounds.allocator_kept(item, min_run_time)
            block_limits.append(limit)
            kept = limit["allocator_kept"]
            print(f"  {row['preset']:<5} b={row['batch']:<3} eager {row['speedup']:.2f}x, compiled "
                  f"{limit['compiled_speedup']:.2f}x, GEMM share {limit['gemm_share']:.0%}, "
                  f"{limit['page_faults_per_step']:.0f} faults/step; allocator kept: {kept['speedup']:.2f}x", flush=True)  # fmt: skip
    block.bounds = block_limits

    print(f"3. Training step at vqa batch 512, fraction of the GEMM peak (target >= {PEAK_FRACTION:.0%})")
    peak_rows = measure([case(f, "vqa", 512, FORWARD_BACKWARD) for f in chosen(MATMUL_FUSIONS) if vqa], peaks, min_run_time, naive=False)  # fmt: skip
    for row in peak_rows:
        item = case(row["fusion"], "vqa", 512, FORWARD_BACKWARD)
        row.update(bounds.step_profile(bounds.fusion_for(item), item, row["gflop"] * 1e9, steps=2))
        row["gemm_peak_fraction"] = row["gemm_gflops_per_s"] / peaks[("float32", 1)]
    peak = Section(
        f"3. Training step at `vqa` batch 512, fraction of the GEMM peak (target >= {PEAK_FRACTION:.0%}; FLOPs: 3x the forward's closed form)",
        peak_rows,
        [r for r in peak_rows if r["peak_fraction"] < PEAK_FRACTION],
    )

    large = [r for r in everything if r["fusion"] in ("tucker", "block_tucker") and r["pass"] == "forward" and r["batch"] >= 256]  # fmt: skip
    full_cores = Section(
        "4. Tucker and BlockTucker forward at large batch against `nn.Bilinear` (target >= 1.0x)",
        large,
        [r for r in large if r["speedup"] < 1.0],
    )

    print(f"E. bfloat16 against float32, forward, vqa batch 512 (AMX: {'yes' if has_amx() else 'no'})")
    bf16_rows = measure([case(f, "vqa", 512, "forward", dtype="bfloat16") for f in chosen(MATMUL_FUSIONS) if vqa], peaks, min_run_time, naive=False)  # fmt: skip
    fp32_rows = measure([case(f, "vqa", 512, "forward") for f in chosen(MATMUL_FUSIONS) if vqa], peaks, min_run_time, naive=False)  # fmt: skip
    for row, exact in zip(bf16_rows, fp32_rows):
        row["float32_ms"] = exact["median_ms"]
        row["bf16_speedup"] = exact["median_ms"] / row["median_ms"]
        row["bf16_vs_fp32_error"] = bfloat16_error(case(row["fusion"], "vqa", 64, "forward"))
    bf16 = Section("E1. bfloat16 with AMX against float32, forward, `vqa` batch 512 (earlier target >= 3x)", bf16_rows,
                   [r for r in bf16_rows if r["bf16_speedup"] < 3])  # fmt: skip
    trained = [r for r in everything + block_rows if r.get("saved_mb") is not None]
    memory = Section(
        "E2. Memory saved for backward, against the plain formulation's (earlier target: no more)",
        trained,
        [r for r in trained if r["saved_mb"] > r["naive_saved_mb"] * 1.001 + 1e-3],
    )
    sections = [never_slower, overhead_section, block, peak, full_cores, bf16, memory]

    args.out.mkdir(parents=True, exist_ok=True)
    run = {"script": "benchmarks/targets.py", "quick": args.quick, "min_run_time": min_run_time, "minutes": (time.perf_counter() - started) / 60}  # fmt: skip
    report = Report(describe_machine(), {f"{d}@{t}t": v for (d, t), v in peaks.items()},
                    [r for s in [*sections[:4], bf16] for r in s.rows], run=run)  # fmt: skip
    outputs[0].write_text(json.dumps({**report.to_dict(), "block_bounds": block.bounds}, indent=2) + "\n")
    report.write_csv(outputs[1])
    text = markdown(sections, report, args)
    outputs[2].write_text(text)
    print(text)


def ratio_table(rows: list[dict[str, Any]], missed: list[dict[str, Any]]) -> list[str]:
    lines = [
        "| fusion | preset | batch | pass | fusionlib ms | plain ms | ratio | page faults per step, fusionlib / plain |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        flag = " **missed**" if r in missed else ""
        repeat = f", again {r['repeat_speedup']:.2f}x" if "repeat_speedup" in r else ""
        faults = (f"{r['page_faults_per_step']:.0f} / {r['plain_page_faults_per_step']:.0f}"
                  if "page_faults_per_step" in r else "")  # fmt: skip
        lines.append(f"| {r['fusion']} | {r['preset']} | {r['batch']} | {pass_label(r)} | {r['median_ms']:.3f} | "
                     f"{r['naive_median_ms']:.3f} | {r['speedup']:.2f}x{repeat}{flag} | {faults} |")  # fmt: skip
    return lines


def bounds_table(limits: list[dict[str, Any]]) -> list[str]:
    """Target 2's bounds: what the training step gains compiled, where its time goes, what the allocator costs."""
    lines = [
        "What bounds BLOCK's training step (`benchmarks/bounds.py`): *compiled* is fusionlib under",
        "`torch.compile` against the plain formulation in eager mode (Python and dispatch gone, elementwise",
        "work fused); *GEMM share* is the step's CPU time in matrix-multiply kernels; *faults* are minor page",
        "faults per step (freshly allocated gradients, zero-filled on first touch); *allocator kept* re-times",
        "both in a process whose allocator keeps freed memory, so that no step faults.",
        "",
        "| preset | batch | eager ratio | compiled ratio | GEMM share | faults per step, fusionlib / plain | allocator kept: fusionlib ms / plain ms | ratio | faults |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in limits:
        kept = r["allocator_kept"]
        lines.append(f"| {r['preset']} | {r['batch']} | {r['speedup']:.2f}x | {r['compiled_speedup']:.2f}x | {r['gemm_share']:.0%} | "
                     f"{r['page_faults_per_step']:.0f} / {r['plain_page_faults_per_step']:.0f} | {kept['ms']:.3f} / {kept['plain_ms']:.3f} | "
                     f"{kept['speedup']:.2f}x | {kept['page_faults_per_step']:.0f} / {kept['plain_page_faults_per_step']:.0f} |")  # fmt: skip
    return lines


def pass_label(row: dict[str, Any]) -> str:
    return "training" if row["pass"] == FORWARD_BACKWARD else "forward"


def markdown(sections: list[Section], report: Report, args: argparse.Namespace) -> str:
    never_slower, overhead, block, peak, full_cores, bf16, memory = sections
    chosen = f" --fusions {' '.join(args.fusions)}" if args.fusions else ""
    chosen += f" --presets {' '.join(args.presets)}" if tuple(args.presets) != ("beef", "vqa") else ""
    chosen += f" --batches {' '.join(map(str, args.batches))}" if args.batches else ""
    command = (
        "python benchmarks/targets.py" + (" --quick" if args.quick else "") + chosen + f" --out {args.out}"
    )
    lines = [f"`{command}` ({report.run['minutes']:.0f} min): {report.header()}", ""]
    worst = min(never_slower.rows, key=lambda r: r["speedup"])
    lines += [f"#### {never_slower.title}: {never_slower.verdict}", "",
              f"{len(never_slower.rows)} cases; the lowest ratio is {worst['speedup']:.2f}x ({worst['fusion']} {worst['preset']} "
              f"batch {worst['batch']} {pass_label(worst)}).", ""]  # fmt: skip
    if never_slower.missed:
        worst = min(never_slower.missed, key=lambda r: max(r["speedup"], r["repeat_speedup"]))
        lines += [f"Of the cases below the line twice, the lowest is {worst['fusion']} {worst['preset']} batch {worst['batch']} "
                  f"{pass_label(worst)}: {worst['speedup']:.2f}x, then {worst['repeat_speedup']:.2f}x.", ""]  # fmt: skip
    lines += [f"- {note}" for note in never_slower.notes] + ([""] if never_slower.notes else [])
    lines += [*ratio_table(never_slower.rows, never_slower.missed), ""]
    lines += [
        f"#### {overhead.title}: {overhead.verdict}",
        "",
        "A/A: the plain formulation against an exact copy of itself, timed the same way; what two identical",
        "modules differ by is the resolution of the overhead column.",
        "",
        "| fusion | fusionlib us | plain us | overhead us | A/A us |",
        "|---|---|---|---|---|",
    ]
    for r in overhead.rows:
        lines.append(f"| {r['fusion']} | {r['median_ms'] * 1e3:.1f} | {r['naive_median_ms'] * 1e3:.1f} | "
                     f"{(r['median_ms'] - r['naive_median_ms']) * 1e3:+.1f}{' **missed**' if r in overhead.missed else ''} | "
                     f"{r['noise_floor_us']:+.1f} |")  # fmt: skip
    lines += ["", f"#### {block.title}: {block.verdict}", "", *ratio_table(block.rows, block.missed), ""]
    lines += [*bounds_table(block.bounds), ""] if block.bounds else []
    lines += [
        f"#### {peak.title}: {peak.verdict}",
        "",
        "GEMM share: the step's CPU time in matrix-multiply kernels (torch.profiler); GEMM kernels' rate: the",
        "step's FLOPs over that time, of the peak. A step whose kernels run near the peak while the step does",
        "not is bound by its other work.",
        "",
        "| fusion | ms | GFLOP/s | of peak | GEMM share | GEMM kernels' rate, of peak |",
        "|---|---|---|---|---|---|",
    ]
    for r in peak.rows:
        lines.append(f"| {r['fusion']} | {r['median_ms']:.1f} | {r['gflops_per_s']:.0f} | {r['peak_fraction']:.0%}{' **missed**' if r in peak.missed else ''} | "
                     f"{r['gemm_share']:.0%} | {r['gemm_peak_fraction']:.0%} |")  # fmt: skip
    lines += ["", f"#### {full_cores.title}: {full_cores.verdict}", "", *ratio_table(full_cores.rows, full_cores.missed), ""]  # fmt: skip
    lines += [f"#### {bf16.title}: {bf16.verdict}", "", "| fusion | float32 ms | bfloat16 ms | speed-up | error |", "|---|---|---|---|---|"]  # fmt: skip
    for r in bf16.rows:
        lines.append(f"| {r['fusion']} | {r['float32_ms']:.1f} | {r['median_ms']:.1f} | {r['bf16_speedup']:.2f}x | {r['bf16_vs_fp32_error']:.4f} |")  # fmt: skip
    lines += ["", f"#### {memory.title}: {memory.verdict}", ""]
    lines += [f"- {r['fusion']} {r['preset']} batch {r['batch']}: {r['saved_mb']:.2f} MB against {r['naive_saved_mb']:.2f} MB" for r in memory.missed]  # fmt: skip
    lines += ["", "`torch.compile`'s gains (target 5) come from `benchmarks/compiled.py`: see below."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
