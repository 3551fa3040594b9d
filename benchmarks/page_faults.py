"""Steady-state page faults and time of a training step, each module in a fresh process, default allocator.

What a user's training loop pays: after warm-up steps, the minor page faults per step (memory glibc
handed back to the system and the kernel zero-fills again on first touch) and the step's time, for
fusionlib and its plain formulation. glibc's thresholds adapt to what the process allocated before, so
each measurement runs in a fresh process that builds *both* modules (the same allocation history) and
steps only one; and since the count still moves from process to process, each row is ``--repeats``
processes per formulation, reported as the median and the range.

    python benchmarks/page_faults.py --fusion block --preset vqa --batches 1 16 64 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from typing import Any

import torch


def measure(fusion: str, preset: str, batch: int, which: str, warmup: int, steps: int) -> dict[str, Any]:
    """One module's steps in this process: milliseconds and minor page faults per step, and each step's
    count of faults."""
    import bounds  # benchmarks/bounds.py, beside this script
    from bounds import case_for

    from fusionlib.bench.reference import reference_for
    from fusionlib.bench.runner import FORWARD_BACKWARD, prepare

    torch.set_num_threads(1)
    item = case_for(fusion, preset, batch, FORWARD_BACKWARD)
    fusion = bounds.fusion_for(item)
    plain = reference_for(fusion)  # built in both processes, so that their heaps have one history
    module = plain if which == "plain" else fusion
    step, _ = prepare(module, item)
    for _ in range(warmup):
        step()
    faults, elapsed = [], 0.0
    for _ in range(steps):
        before, started = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.perf_counter()
        step()
        elapsed += time.perf_counter() - started
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    return {"ms_per_step": elapsed / steps * 1e3, "faults_per_step": sum(faults) / steps, "each_step": faults}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fusion", default="block")
    parser.add_argument("--preset", default="vqa", choices=("beef", "vqa"))
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 16, 64])
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5, help="fresh processes per formulation and batch")
    parser.add_argument(
        "--each-step", action="store_true", help="also print every process's faults, step by step"
    )
    parser.add_argument("--child", choices=("fusionlib", "plain"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        result = measure(args.fusion, args.preset, args.batches[0], args.child, args.warmup, args.steps)
        print(json.dumps(result))
        return
    print(f"{args.fusion} at {args.preset}, training step, 1 thread, default allocator, "
          f"{args.repeats} processes per cell: median (lowest-highest)")  # fmt: skip
    print("| batch | fusionlib ms | faults/step | plain ms | faults/step | ratio of medians |")
    print("|---|---|---|---|---|---|")
    for batch in args.batches:
        rows: dict[str, list[dict[str, Any]]] = {"fusionlib": [], "plain": []}
        for _ in range(args.repeats):
            for which in rows:  # interleaved, so that a drift of the machine falls on both
                command = [sys.executable, __file__, "--child", which, "--fusion", args.fusion, "--preset", args.preset,
                           "--batches", str(batch), "--warmup", str(args.warmup), "--steps", str(args.steps)]  # fmt: skip
                output = subprocess.run(command, check=True, capture_output=True, text=True).stdout
                rows[which].append(json.loads(output.strip().splitlines()[-1]))
        cells = {
            which: {key: _spread([run[key] for run in runs]) for key in ("ms_per_step", "faults_per_step")}
            for which, runs in rows.items()
        }
        ours, plain = cells["fusionlib"], cells["plain"]
        ratio = plain["ms_per_step"][0] / ours["ms_per_step"][0]
        print(f"| {batch} | {_cell(ours['ms_per_step'], '.1f')} | {_cell(ours['faults_per_step'], '.0f')} | "
              f"{_cell(plain['ms_per_step'], '.1f')} | {_cell(plain['faults_per_step'], '.0f')} | {ratio:.2f}x |",
              flush=True)  # fmt: skip
        if args.each_step:
            for which, runs in rows.items():
                for run in runs:
                    print(f"  batch {batch}, {which}, faults step by step: {run['each_step']}")


def _spread(values: list[float]) -> tuple[float, float, float]:
    """Median, lowest and highest."""
    return statistics.median(values), min(values), max(values)


def _cell(spread: tuple[float, float, float], spec: str) -> str:
    median, low, high = spread
    return f"{median:{spec}} ({low:{spec}}-{high:{spec}})"


if __name__ == "__main__":
    main()
