"""A short tour of fusionlib: every fusion at the BEEF paper's sizes, then BLOCK learning a bilinear rule.

Run with ``python examples/quickstart.py`` (or ``python -m examples.quickstart`` from the clone): it needs
nothing but fusionlib.
"""

from __future__ import annotations

from typing import Any

import torch

import fusionlib as fl
from fusionlib.bench import PRESETS

# The BEEF explanation module fuses a 26-d trajectory with a 256-d feature into 7 cause logits.
INPUT_DIMS, OUTPUT_DIM = (26, 256), 7
# Each fusion's settings at those sizes (fusionlib.bench's "beef" preset), with a 64-wide Tucker core.
SETTINGS = {**PRESETS["beef"].settings, "tucker": {"mm_dim": 64}}


def settings_for(name: str) -> dict[str, Any]:
    """The settings above for ``name`` (a copy); a fusion not listed gets its defaults."""
    return dict(SETTINGS.get(name, {}))


def print_table() -> None:
    """Every registered fusion; one whose output size its inputs fix (FiLM: the first input's) has it."""
    print(f"{'fusion':<13}{'parameters':>12}{'MFLOP/row':>11}  n-ary  output of (12, 26) with (1, 256)")
    for name in fl.list_fusions():
        cls = fl.get_fusion_class(name)
        output_dim = cls.required_output_dim(INPUT_DIMS) or OUTPUT_DIM
        settings = settings_for(name)
        fusion = fl.create(name, INPUT_DIMS, output_dim, **settings)
        out = fusion(torch.randn(12, 26), torch.randn(1, 256))
        flops = cls.flops(INPUT_DIMS, output_dim, **settings) / 1e6
        n_ary = "no" if getattr(cls, "max_inputs", None) == 2 else "yes"
        print(f"{name:<13}{fl.count_parameters(fusion):>12,}{flops:>11.2f}  {n_ary:<5}  {tuple(out.shape)}")


def train_block(steps: int = 300, rank: int = 4) -> None:
    """BLOCK learns which of 7 classes a bilinear rule of (trajectory, feature) picks: the argmax of
    ``sum_r c_r (a_r . x)(b_r . v)``, a rule of rank ``rank`` that no sum of the inputs can express."""
    generator = torch.Generator().manual_seed(0)
    factors = [torch.randn(rank, d, generator=generator) for d in (*INPUT_DIMS, OUTPUT_DIM)]

    def rule(x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return torch.einsum("ri,rj,ro,bi,bj->bo", *factors, x, v).argmax(-1)

    torch.manual_seed(0)
    fusion = fl.BLOCK(INPUT_DIMS, OUTPUT_DIM, **settings_for("block"))
    optimizer = torch.optim.Adam(fusion.parameters(), lr=1e-2)
    test_x, test_v = torch.randn(512, 26, generator=generator), torch.randn(512, 256, generator=generator)
    test_y = rule(test_x, test_v)
    for step in range(steps + 1):
        x, v = torch.randn(64, 26, generator=generator), torch.randn(64, 256, generator=generator)
        loss = torch.nn.functional.cross_entropy(fusion(x, v), rule(x, v))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 75 == 0:
            with torch.no_grad():
                accuracy = (fusion(test_x, test_v).argmax(-1) == test_y).float().mean()
            print(
                f"step {step:>4}  loss {loss.item():.3f}  test accuracy {accuracy:.1%} (chance {1 / 7:.1%})"
            )


if __name__ == "__main__":
    print_table()
    print()
    train_block()
