"""How far float32 rounding moves the normalised fusions, for the tolerances of a property test.

For each fusion with ``normalize=True`` at ``mm_dim`` 1..32 and 30 seeds: the largest difference between a
row computed in its batch and the same row alone, and between float32 and the same weights in float64.
Prints the worst per fusion. These are the numbers behind docs/testing.md, "Tolerances".

    python benchmarks/tolerances.py        # about 20 s
"""

from __future__ import annotations

import torch

import fusionlib as fl

NORMALISING = ("block", "block_tucker", "linear_sum", "mcb", "mfb", "mfh", "mlb", "mutan", "tucker")


def worst_differences(name: str, mm_dim: int, seeds: int = 30) -> tuple[float, float]:
    batch_gap = dtype_gap = 0.0
    for seed in range(seeds):
        torch.manual_seed(seed)
        hyperparameters = {"mm_dim": max(mm_dim, 2) if name == "mcb" else mm_dim, "normalize": True}
        if name in ("block", "block_tucker"):
            hyperparameters["chunks"] = 1
        fusion = fl.create(name, (5, 7), 3, **hyperparameters).eval()
        x, y = torch.randn(6, 5), torch.randn(6, 7)
        with torch.no_grad():
            batched = fusion(x, y)
            alone = torch.stack([fusion(x[row], y[row]) for row in range(len(x))])
            double = fusion.double()(x.double(), y.double()).float()
        batch_gap = max(batch_gap, float((batched - alone).abs().max()))
        dtype_gap = max(dtype_gap, float((batched - double).abs().max()))
    return batch_gap, dtype_gap


def main() -> None:
    print(f"{'fusion':<14}{'row alone vs in batch':>24}{'float32 vs float64':>22}   (worst over mm_dim 1-32)")
    for name in NORMALISING:
        gaps = [worst_differences(name, mm_dim) for mm_dim in (1, 2, 4, 8, 16, 32)]
        print(f"{name:<14}{max(g[0] for g in gaps):>24.1e}{max(g[1] for g in gaps):>22.1e}")


if __name__ == "__main__":
    main()
