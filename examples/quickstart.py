"""A short tour of fusionlib: every fusion at the BEEF paper's sizes, then BLOCK learning a bilinear rule.

Run with ``python -m examples.quickstart``.
"""

from __future__ import annotations

import torch

import fusionlib as fl

from .fusion_settings import SETTINGS, settings_for

# The BEEF explanation module fuses a 26-d trajectory with a 256-d feature into 7 cause logits.
INPUT_DIMS, OUTPUT_DIM = (26, 256), 7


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


def train_block(steps: int = 600) -> None:
    """BLOCK learns which of 7 classes a bilinear rule of (trajectory, feature) picks."""
    generator = torch.Generator().manual_seed(0)
    teacher = torch.randn(OUTPUT_DIM, *INPUT_DIMS, generator=generator)
    fusion = fl.BLOCK(INPUT_DIMS, OUTPUT_DIM, **SETTINGS["block"])
    optimizer = torch.optim.Adam(fusion.parameters(), lr=1e-2)
    test_x, test_v = torch.randn(512, 26, generator=generator), torch.randn(512, 256, generator=generator)
    test_y = torch.einsum("oij,bi,bj->bo", teacher, test_x, test_v).argmax(-1)
    for step in range(steps + 1):
        x, v = torch.randn(64, 26, generator=generator), torch.randn(64, 256, generator=generator)
        y = torch.einsum("oij,bi,bj->bo", teacher, x, v).argmax(-1)
        loss = torch.nn.functional.cross_entropy(fusion(x, v), y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 150 == 0:
            with torch.no_grad():
                accuracy = (fusion(test_x, test_v).argmax(-1) == test_y).float().mean()
            print(
                f"step {step:>4}  loss {loss.item():.3f}  test accuracy {accuracy:.1%} (chance {1 / 7:.1%})"
            )


if __name__ == "__main__":
    print_table()
    print()
    train_block()
