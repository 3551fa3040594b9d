"""fusionlib's per-call overhead over the plain formulation, with warm caches and with cold ones.

Every size is 2 (``mm_dim`` 2, a hidden width of 2), so that a call is all Python and dispatch and the
difference between fusionlib and its plain formulation is fusionlib's own per-call work. "Cold" touches
an 8 MB buffer (more than a core's L2 cache) before each call, as a call whose weights are larger than
the cache leaves it: the same Python then costs more. One thread; each formulation called alternately,
medians over ``--repeats`` calls (the first 10 % dropped).

    python benchmarks/cold_overhead.py                      # 23 s on 2 cores
    python benchmarks/cold_overhead.py --fusions mfh mutan --repeats 8000
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import torch

import fusionlib as fl
from fusionlib.bench.reference import reference_for

# The smallest configuration of each option that sizes a fusion: every width 2.
TINY = {"mm_dim": 2, "dimensions": [2], "rank": 1, "factor": 2, "chunks": 1}


def tiny_fusion(name: str) -> torch.nn.Module:
    cls = fl.get_fusion_class(name)
    options = {key: value for key, value in TINY.items() if key in cls.options}
    output = cls.required_output_dim((2, 2)) or 2
    return fl.create(name, (2, 2), output, **options).eval()


def per_call_us(
    fusion: torch.nn.Module, plain: torch.nn.Module, repeats: int, flush: Any
) -> tuple[float, float]:
    inputs = [torch.randn(1, 2), torch.randn(1, 2)]
    times: dict[str, list[int]] = {"fusionlib": [], "plain": []}
    with torch.inference_mode():
        for _ in range(repeats):
            for label, module in (("fusionlib", fusion), ("plain", plain)):
                if flush is not None:
                    flush.add_(1.0)
                started = time.perf_counter_ns()
                module(*inputs)
                times[label].append(time.perf_counter_ns() - started)
    skip = repeats // 10
    ours, theirs = (statistics.median(times[k][skip:]) / 1e3 for k in ("fusionlib", "plain"))
    return ours, theirs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fusions", nargs="+", default=["mlb", "mfb", "mfh", "mutan", "cat_mlp", "tfn"])
    parser.add_argument("--repeats", type=int, default=4000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    flush = torch.zeros(8 * 2**20 // 4)
    print(
        "| fusion | warm: fusionlib us | plain us | overhead us | cold: fusionlib us | plain us | overhead us |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in args.fusions:
        fusion = tiny_fusion(name)
        plain = reference_for(fusion).eval()
        warm = per_call_us(fusion, plain, args.repeats, None)
        cold = per_call_us(fusion, plain, args.repeats, flush)
        print(f"| {name} | {warm[0]:.1f} | {warm[1]:.1f} | {warm[0] - warm[1]:+.1f} | "
              f"{cold[0]:.1f} | {cold[1]:.1f} | {cold[0] - cold[1]:+.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
