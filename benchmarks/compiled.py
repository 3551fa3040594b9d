"""What ``torch.compile`` gains for each fusion: eager against compiled, side by side, one thread.

Every registered fusion at the ``beef`` preset, batch 1, 16 and 256, forward (inference) and training step
(forward and backward, inputs requiring grad). Each (fusion, batch, pass) is compiled afresh with
``dynamic=False``, as a user compiling for one shape gets it; the compile time is reported beside the
ratio, so a user sees what the speed-up costs up front. The two are timed in alternating rounds, and
the compiled output is checked against the eager one first.

    python benchmarks/compiled.py --out DIR            # about 15 minutes on 2 cores
    python benchmarks/compiled.py --fusions block mlb --batches 1 16
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

# The compile time a user meets the first time: inductor's on-disk caches would serve a second run's
# compilations from this run's, in seconds. Set before torch is imported, which reads them.
os.environ.setdefault("TORCHINDUCTOR_FX_GRAPH_CACHE", "0")
os.environ.setdefault("TORCHINDUCTOR_AUTOGRAD_CACHE", "0")

import torch

import fusionlib as fl
from fusionlib.bench import Case, describe_machine, get_preset
from fusionlib.bench.runner import FORWARD_BACKWARD, prepare, timed

PASSES = ("forward", FORWARD_BACKWARD)


def compiled_ratio(case: Case, min_run_time: float, rounds: int = 3) -> dict[str, Any]:
    """Eager and compiled medians (ms) of one case, the compile time (s) and their ratio."""
    torch._dynamo.reset()  # a fresh cache: instances of one class share their forward's compiled code
    torch.manual_seed(0)
    eager = fl.create(case.fusion, case.input_dims, case.output_dim, **case.hyperparameters)
    compiled = torch.compile(eager, dynamic=False)
    started = time.perf_counter()
    compiled_step, inputs = prepare(compiled, case)  # the first call compiles
    compile_s = time.perf_counter() - started
    eager_step, _ = prepare(eager, case)
    with torch.no_grad():
        eager.eval(), compiled.eval()
        torch.testing.assert_close(compiled(*inputs), eager(*inputs), rtol=1e-3, atol=1e-4)
    prepare(eager, case), prepare(compiled, case)  # back to the case's mode
    times: list[list[float]] = [[], []]
    for _ in range(rounds):
        for slot, step in enumerate((eager_step, compiled_step)):
            times[slot].append(timed(step, case.threads, min_run_time / rounds)[0] * 1e3)
    eager_ms, compiled_ms = (sorted(t)[rounds // 2] for t in times)
    return {
        "fusion": case.fusion,
        "batch": case.batch,
        "pass": case.pass_name,
        "eager_ms": eager_ms,
        "compiled_ms": compiled_ms,
        "speedup": eager_ms / compiled_ms,
        "compile_s": compile_s,
    }


def table(rows: list[dict[str, Any]], batches: list[int]) -> str:
    """Markdown: one row per fusion, one column per (pass, batch), each cell the compiled speed-up."""
    cells = {(r["fusion"], r["pass"], r["batch"]): r for r in rows}
    columns = [(p, b) for p in PASSES for b in batches]
    names = ["forward" if p == "forward" else "training" for p, _ in columns]
    header = "| fusion | " + " | ".join(f"{n} b{b}" for n, (_, b) in zip(names, columns)) + " | compile (s) |"
    lines = [header, "|---" * (len(columns) + 2) + "|"]
    for fusion in dict.fromkeys(r["fusion"] for r in rows):
        found = [cells.get((fusion, p, b)) for p, b in columns]
        ratios = [f"{c['speedup']:.2f}x" if c else "" for c in found]
        compile_times = [c["compile_s"] for c in found if c]
        span = f"{min(compile_times):.1f}-{max(compile_times):.1f}" if compile_times else ""
        lines.append(f"| {fusion} | " + " | ".join(ratios) + f" | {span} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmark-results"))
    parser.add_argument("--fusions", nargs="+", default=None, help="registry names (default: every fusion)")
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 16, 256])
    parser.add_argument("--min-run-time", type=float, default=0.3)
    parser.add_argument(
        "--overwrite", action="store_true", help="replace the results of an earlier run in --out"
    )
    args = parser.parse_args()
    json_path, markdown_path = args.out / "compiled.json", args.out / "compiled.md"
    if not args.overwrite and (json_path.exists() or markdown_path.exists()):
        parser.error(f"{json_path} holds an earlier run: pass another --out, or --overwrite to replace it")
    torch.set_num_threads(1)  # as the Timer runs it: a thread count change would recompile
    preset = get_preset("beef")
    fusions = args.fusions or list(preset.settings)
    rows = []
    for fusion in fusions:
        for pass_name in PASSES:
            for batch in args.batches:
                case = Case(
                    fusion, preset.input_dims, preset.output_dim_for(fusion), preset.hyperparameters(fusion),
                    batch, "float32", pass_name, "auto", 1, preset.name,
                )  # fmt: skip
                row = compiled_ratio(case, args.min_run_time)
                rows.append(row)
                print(f"  {fusion:<12} b={batch:<4} {pass_name:<16} eager {row['eager_ms']:8.3f} ms  "
                      f"compiled {row['compiled_ms']:8.3f} ms  {row['speedup']:5.2f}x  "
                      f"(compile {row['compile_s']:.0f} s)", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    report = {"machine": describe_machine(), "fusionlib": fl.__version__, "rows": rows}
    json_path.write_text(json.dumps(report, indent=1))
    markdown = table(rows, args.batches)
    markdown_path.write_text(markdown)
    print(markdown)
    print(f"wrote {json_path}")


if __name__ == "__main__":
    main()
