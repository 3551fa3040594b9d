"""What bounds a case that misses its target: the measurements behind each gap's stated cause.

`benchmarks/targets.py` reports these beside the targets they explain:

- `noise_floor`: the plain formulation against an exact copy of itself, timed as a case is. Two
  identical modules differ only by the machine's noise, so this is the resolution of the per-call
  overhead column (target 1b).
- `page_faults_per_step` and `step_profile`: a step's share of CPU time in matrix-multiply kernels and the rate those kernels
  reach (torch.profiler), and its minor page faults (fresh memory the kernel zero-fills on first touch:
  what freeing and re-allocating each step's gradients costs). A step whose matrix multiplies run
  near the GEMM peak while it is far from the peak overall is bound by its other work (target 3).
- `allocator_kept`: a case re-timed in a fresh process whose glibc allocator keeps freed memory
  (``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_``), so that no step page-faults: the share of
  the step that is the allocator's (target 2 at the ``vqa`` sizes). A process setting, which a
  library must not make for its users; it is measured here only to name the cost.
- `compiled_against_plain`: the fusion under ``torch.compile`` against the plain formulation, eager:
  the step with Python and dispatch removed and the elementwise work fused, the ceiling the issue
  named for eager code (target 2 at the ``beef`` sizes).

    python benchmarks/bounds.py --case block vqa 1 training   # one case in this process, as JSON
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import resource
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fusionlib import create
from fusionlib.bench import Case, get_preset
from fusionlib.bench.reference import reference_for
from fusionlib.bench.runner import FORWARD_BACKWARD, measure_side_by_side, prepare, timed

# The kernels whose FLOPs are a GEMM peak's: profiler names of the matrix products on CPU.
GEMM_KERNELS = frozenset(
    {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addbmm", "aten::mv", "aten::addmv"}
)
# glibc keeps freed memory instead of returning it to the system: no fresh pages, no page faults.
KEEP_FREED_MEMORY = {"MALLOC_MMAP_THRESHOLD_": str(2**30), "MALLOC_TRIM_THRESHOLD_": str(2**40)}


def case_for(fusion: str, preset: str, batch: int, pass_name: str, dtype: str = "float32") -> Case:
    """The case targets.py measures: the preset's sizes and the fusion's settings there, one thread."""
    settings = get_preset(preset)
    return Case(
        fusion, settings.input_dims, settings.output_dim_for(fusion), settings.hyperparameters(fusion),
        batch, dtype, pass_name, "auto", 1, preset,
    )  # fmt: skip


def fusion_for(item: Case) -> nn.Module:
    """The fusion of a case, seeded as `fusionlib.bench.runner.run_case` seeds it."""
    torch.manual_seed(0)
    return create(item.fusion, item.input_dims, item.output_dim, **item.hyperparameters)


def noise_floor(item: Case, min_run_time: float) -> float:
    """Microseconds between the plain formulation and a copy of itself, timed side by side as a case is
    (alternating rounds, each one's median round): what two identical modules differ by on this machine."""
    plain = reference_for(fusion_for(item))
    first, second = measure_side_by_side(plain, copy.deepcopy(plain), item, min_run_time)
    return (first["median_ms"] - second["median_ms"]) * 1e3


def page_faults_per_step(module: nn.Module, item: Case, steps: int = 3) -> float:
    """Minor page faults per step of a case, after one step that warms the allocator up."""
    step, _ = prepare(module, item)
    with _threads(item.threads):  # as the timer runs a case: torch.utils.benchmark sets them only there
        step()
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(steps):
            step()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / steps


def step_profile(module: nn.Module, item: Case, flops: float, steps: int = 3) -> dict[str, Any]:
    """A step's share of CPU time in `GEMM_KERNELS`, their rate (GFLOP/s, from the closed-form
    ``flops`` of one step) and the minor page faults per step."""
    from torch.profiler import ProfilerActivity, profile

    faults = page_faults_per_step(module, item, steps)
    step, _ = prepare(module, item)
    with _threads(item.threads), _native_stderr_silenced(), profile(activities=[ProfilerActivity.CPU]) as profiled:  # fmt: skip
        for _ in range(steps):
            step()
    events = profiled.key_averages()
    total = sum(event.self_cpu_time_total for event in events)
    gemm = sum(event.self_cpu_time_total for event in events if event.key in GEMM_KERNELS)
    gemm_seconds = gemm / 1e6 / steps
    return {
        "gemm_share": gemm / total if total else 0.0,
        "gemm_gflops_per_s": flops / gemm_seconds / 1e9 if gemm_seconds else None,
        "page_faults_per_step": faults,
    }


@contextlib.contextmanager
def _threads(count: int) -> Iterator[None]:
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@contextlib.contextmanager
def _native_stderr_silenced() -> Iterator[None]:
    """The profiler's native library logs two lines to file descriptor 2 per session, which no setting
    turns off; a Python exception raised inside still propagates and prints after."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def compiled_against_plain(item: Case, min_run_time: float, rounds: int = 3) -> dict[str, float]:
    """The fusion compiled (inductor, one shape) against the plain formulation in eager mode."""
    torch._dynamo.reset()
    fusion = fusion_for(item)
    plain = reference_for(fusion)
    compiled = torch.compile(fusion, dynamic=False)
    steps = [prepare(compiled, item)[0], prepare(plain, item)[0]]  # the first call compiles
    times: list[list[float]] = [[], []]
    for _ in range(rounds):
        for slot, step in enumerate(steps):
            times[slot].append(timed(step, item.threads, min_run_time / rounds)[0] * 1e3)
    compiled_ms, plain_ms = (sorted(t)[rounds // 2] for t in times)
    return {"compiled_ms": compiled_ms, "plain_ms": plain_ms, "compiled_speedup": plain_ms / compiled_ms}


def allocator_kept(item: Case, min_run_time: float) -> dict[str, float]:
    """The case side by side in a fresh process whose allocator keeps freed memory (`KEEP_FREED_MEMORY`)."""
    pass_label = "training" if item.pass_name == FORWARD_BACKWARD else "forward"
    arguments = [
        "--case",
        item.fusion,
        item.preset,
        str(item.batch),
        pass_label,
        "--min-run-time",
        str(min_run_time),
    ]
    command = [sys.executable, str(Path(__file__)), *arguments]
    result = subprocess.run(
        command, env={**os.environ, **KEEP_FREED_MEMORY}, capture_output=True, text=True, check=True
    )
    return json.loads(result.stdout)


def side_by_side(item: Case, min_run_time: float) -> dict[str, float]:
    """fusionlib and the plain formulation timed side by side, with each one's page faults per step."""
    fusion = fusion_for(item)
    plain = reference_for(fusion)
    ours, theirs = measure_side_by_side(fusion, plain, item, min_run_time)
    return {
        "ms": ours["median_ms"],
        "plain_ms": theirs["median_ms"],
        "speedup": theirs["median_ms"] / ours["median_ms"],
        "page_faults_per_step": page_faults_per_step(fusion, item, steps=2),
        "plain_page_faults_per_step": page_faults_per_step(plain, item, steps=2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", nargs=4, metavar=("FUSION", "PRESET", "BATCH", "PASS"), required=True,
                        help="PASS: forward or training")  # fmt: skip
    parser.add_argument("--min-run-time", type=float, default=0.3)
    args = parser.parse_args()
    fusion, preset, batch, pass_label = args.case
    torch.set_num_threads(1)
    item = case_for(fusion, preset, int(batch), FORWARD_BACKWARD if pass_label == "training" else "forward")
    print(json.dumps(side_by_side(item, args.min_run_time)))


if __name__ == "__main__":
    main()
