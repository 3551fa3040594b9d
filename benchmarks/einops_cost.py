"""What an einops pattern costs on the hot path, against the torch view it would replace.

The fusions' pooling runs on every forward: ``"... (r d) -> ... d"`` (MUTAN's and BLOCK's rank sum) and
``"... (d k) -> ... d"`` (MFB's factor pooling). einops caches its recipes, but at the sizes of a
batch-1 call its dispatch is a large part of the call, so the library keeps ``unflatten`` + ``sum``
with the pattern in a comment, and uses einops where the cost does not matter (state-dict conversion).
Run: ``python benchmarks/einops_cost.py`` (about 20 s). Timings by torch.utils.benchmark, one thread.
"""

from __future__ import annotations

import einops
import torch
import torch.utils.benchmark as benchmark

CASES = {
    "rank sum (r=15, d=256)": (15, 256),
    "factor pool (d=256, k=5)": (256, 5),
}


def median_us(statement: str, variables: dict[str, object]) -> float:
    timer = benchmark.Timer(statement, globals={"einops": einops, **variables}, num_threads=1)
    return timer.blocked_autorange(min_run_time=1.0).median * 1e6


def main() -> None:
    print(f"{'case':<28} {'rows':>5} {'torch us':>9} {'einops us':>10} {'ratio':>6}")
    for name, (slow, fast) in CASES.items():
        for rows in (1, 16, 256):
            z = torch.randn(rows, slow * fast)
            if name.startswith("rank"):
                plain = median_us("z.unflatten(-1, (r, -1)).sum(-2)", {"z": z, "r": slow})
                pattern = median_us('einops.reduce(z, "... (r d) -> ... d", "sum", r=r)', {"z": z, "r": slow})
            else:
                plain = median_us("z.unflatten(-1, (-1, k)).sum(-1)", {"z": z, "k": fast})
                pattern = median_us('einops.reduce(z, "... (d k) -> ... d", "sum", k=k)', {"z": z, "k": fast})
            print(f"{name:<28} {rows:>5} {plain:>9.1f} {pattern:>10.1f} {pattern / plain:>5.2f}x")


if __name__ == "__main__":
    main()
