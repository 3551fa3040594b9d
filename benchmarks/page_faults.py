"""Steady-state page faults and time of a training step, each module in a fresh process, default allocator.

What a user's training loop pays: after warm-up steps, the minor page faults per step (memory glibc
handed back to the system and the kernel zero-fills again on first touch) and the step's time, for
fusionlib and its plain formulation. A fresh process per measurement, since glibc's thresholds adapt to
what the process allocated before (`targets.py` measures in one long process, after other cases).

    python benchmarks/page_faults.py --fusion block --preset vqa --batches 1 16 64
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import torch


def measure(fusion: str, preset: str, batch: int, which: str, warmup: int, steps: int) -> dict[str, float]:
    """One module's steps in this process: milliseconds and minor page faults per step."""
    import bounds  # benchmarks/bounds.py, beside this script
    from bounds import case_for

    from fusionlib.bench.reference import reference_for
    from fusionlib.bench.runner import FORWARD_BACKWARD, prepare

    torch.set_num_threads(1)
    item = case_for(fusion, preset, batch, FORWARD_BACKWARD)
    module = bounds.fusion_for(item)
    if which == "plain":
        module = reference_for(module)
    step, _ = prepare(module, item)
    for _ in range(warmup):
        step()
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    started = time.perf_counter()
    for _ in range(steps):
        step()
    elapsed = time.perf_counter() - started
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    return {"ms_per_step": elapsed / steps * 1e3, "faults_per_step": faults / steps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fusion", default="block")
    parser.add_argument("--preset", default="vqa", choices=("beef", "vqa"))
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 16, 64])
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--child", choices=("fusionlib", "plain"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        result = measure(args.fusion, args.preset, args.batches[0], args.child, args.warmup, args.steps)
        print(json.dumps(result))
        return
    print(f"{args.fusion} at {args.preset}, training step, 1 thread, default allocator, a process per row")
    print("| batch | fusionlib ms | faults/step | plain ms | faults/step | ratio |")
    print("|---|---|---|---|---|---|")
    for batch in args.batches:
        rows = {}
        for which in ("fusionlib", "plain"):
            command = [sys.executable, __file__, "--child", which, "--fusion", args.fusion, "--preset", args.preset,
                       "--batches", str(batch), "--warmup", str(args.warmup), "--steps", str(args.steps)]  # fmt: skip
            output = subprocess.run(command, check=True, capture_output=True, text=True).stdout
            rows[which] = json.loads(output.strip().splitlines()[-1])
        ours, plain = rows["fusionlib"], rows["plain"]
        print(f"| {batch} | {ours['ms_per_step']:.1f} | {ours['faults_per_step']:.0f} | {plain['ms_per_step']:.1f} | "
              f"{plain['faults_per_step']:.0f} | {plain['ms_per_step'] / ours['ms_per_step']:.2f}x |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
