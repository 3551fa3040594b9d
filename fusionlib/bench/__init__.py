"""Microbenchmarks of fusion cost on CPU: parameters, FLOPs, latency, memory, side by side.

Run ``python -m fusionlib.bench --help`` (or the ``fusionlib-bench`` script), or call
``run_benchmark`` from Python.

Examples:
    >>> from fusionlib.bench import run_benchmark
    >>> report = run_benchmark(["mlb"], preset="beef", batches=[2], passes=["forward"], min_run_time=0.01,
    ...                        measure_peak=False, progress=False)
    >>> report.results[0]["fusion"], report.results[0]["parameters"]
    ('mlb', 74503)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from .machine import describe_machine, gemm_peak, has_amx
from .presets import PRESETS, Preset, get_preset
from .reference import reference_for
from .report import Report
from .runner import DTYPES, PASSES, Case, build_cases, iterate, run_case

__all__ = [
    "PRESETS",
    "Case",
    "Preset",
    "Report",
    "describe_machine",
    "gemm_peak",
    "get_preset",
    "has_amx",
    "reference_for",
    "run_benchmark",
]


def run_benchmark(
    fusions: Sequence[str] | None = None,
    *,
    preset: str | None = "beef",
    batches: Sequence[int] = (1, 16, 256),
    dtypes: Sequence[str] = ("float32",),
    passes: Sequence[str] = ("forward", "forward+backward"),
    threads: Sequence[int] = (1,),
    mode: str = "auto",
    input_dims: Sequence[int] | None = None,
    output_dim: int | None = None,
    hyperparameters: dict[str, Any] | None = None,
    compare_naive: bool = False,
    min_run_time: float = 0.3,
    measure_peak: bool = True,
    progress: bool = True,
    peaks: dict[tuple[str, int], float] | None = None,
) -> Report:
    """Measure every combination of fusions, batch sizes, dtypes, passes and thread counts.

    Args:
        fusions: registered names (default: all).
        preset: ``"beef"``, ``"vqa"`` or None (then ``input_dims``/``output_dim``/``hyperparameters``).
        batches: batch sizes.
        dtypes: ``"float32"``, ``"bfloat16"``, ``"float64"``.
        passes: ``"forward"``, and ``"forward+backward"`` (a training step's two passes; ``"backward"``,
            its former name, is still accepted).
        threads: thread counts (``torch.set_num_threads``).
        mode: ``"inference"`` (eval + inference mode), ``"training"``, or ``"auto"`` (inference for a
            forward pass, training for forward + backward).
        hyperparameters: options for every fusion; ``"name.option"`` for one fusion only.
        compare_naive: also time the reference formulation and check it gives the same output.
        min_run_time: seconds of timing per case (more gives a stabler median).
        measure_peak: measure the GEMM peak of each (dtype, threads) first, for the fraction of peak.
        peaks: GEMM peaks already measured, by ``(dtype, threads)``: not measured again (a sweep's
            runs share them).
    """
    cases, skipped = build_cases(
        fusions, preset, batches, dtypes, passes, threads, mode, input_dims, output_dim, hyperparameters
    )
    peaks = dict(peaks or {})
    if measure_peak:
        for dtype in dtypes:
            for count in threads:
                if (dtype, count) not in peaks:
                    peaks[(dtype, count)] = gemm_peak(DTYPES[dtype], count)
    run = {
        "fusions": list(fusions) if fusions else None,
        "preset": preset,
        "batches": [int(b) for b in batches],
        "dtypes": list(dtypes),
        "passes": sorted({case.pass_name for case in cases}, key=list(PASSES).index),
        "threads": [int(t) for t in threads],
        "mode": mode,
        "input_dims": list(input_dims) if input_dims else None,
        "output_dim": output_dim,
        "hyperparameters": dict(hyperparameters or {}),
        "compare_naive": compare_naive,
        "min_run_time": min_run_time,
    }
    report = Report(
        describe_machine(),
        {f"{dtype}@{count}t": value for (dtype, count), value in peaks.items()},
        skipped=skipped,
        run=run,
    )
    for case in iterate(cases, progress):
        report.results.append(
            run_case(case, compare_naive=compare_naive, min_run_time=min_run_time, peaks=peaks)
        )
    return report
