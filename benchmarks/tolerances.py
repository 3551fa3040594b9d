"""How far float32 rounding moves the normalised fusions, against the bound `fusionlib.testing.tolerances`
derives for them.

For each fusion with ``normalize=True`` at ``mm_dim`` 1..32 and 30 seeds: the largest difference between a
row computed in its batch and the same row alone, and between float32 and the same weights in float64,
each as a fraction of the output's scale, and the derived float32 bound (`fusion_tolerance`). Prints the
worst per fusion and its share of the bound, which must stay below 1 on any CPU (run it with
``ATEN_CPU_CAPABILITY=default`` or ``avx2`` for another CPU's kernels).

    python benchmarks/tolerances.py        # about 20 s
"""

from __future__ import annotations

import torch

import fusionlib as fl
from fusionlib.testing.tolerances import fusion_tolerance

NORMALISING = ("block", "block_tucker", "linear_sum", "mcb", "mfb", "mfh", "mlb", "mutan", "tucker")


def worst_shares(name: str, mm_dim: int, seeds: int = 30) -> tuple[float, float, float]:
    """The worst batch gap and dtype gap (fractions of the output's scale) and the smallest bound."""
    batch_gap = dtype_gap = 0.0
    bound = 1.0
    for seed in range(seeds):
        torch.manual_seed(seed)
        hyperparameters = {"mm_dim": max(mm_dim, 2) if name == "mcb" else mm_dim, "normalize": True}
        if name in ("block", "block_tucker"):
            hyperparameters["chunks"] = 1
        fusion = fl.create(name, (5, 7), 3, **hyperparameters).eval()
        bound = min(bound, fusion_tolerance(fusion, torch.float32).bound)
        x, y = torch.randn(6, 5), torch.randn(6, 7)
        with torch.no_grad():
            batched = fusion(x, y)
            alone = torch.stack([fusion(x[row], y[row]) for row in range(len(x))])
            double = fusion.double()(x.double(), y.double())
        scale = float(double.abs().max())
        batch_gap = max(batch_gap, float((batched - alone).abs().max()) / scale)
        dtype_gap = max(dtype_gap, float((batched.double() - double).abs().max()) / scale)
    return batch_gap, dtype_gap, bound


def main() -> None:
    print(f"{'fusion':<14}{'row alone vs batch':>20}{'float32 vs float64':>20}{'bound':>10}{'share':>8}")
    for name in NORMALISING:
        shares = [worst_shares(name, mm_dim) for mm_dim in (1, 2, 4, 8, 16, 32)]
        batch, dtype = max(s[0] for s in shares), max(s[1] for s in shares)
        bound = min(s[2] for s in shares)
        print(f"{name:<14}{batch:>20.1e}{dtype:>20.1e}{bound:>10.1e}{max(batch, dtype) / bound:>8.2f}")


if __name__ == "__main__":
    main()
