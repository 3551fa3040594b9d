"""The driving example's training step and feature extraction, side by side with the plain formulation.

The example's backbone computes its temporal ``3x1x1`` convolutions as 2-D convolutions over
``(t, h·w)`` (`examples.driving.model.backbone.TemporalConv3d`); the plain formulation is
``nn.Conv3d``, as torchvision writes R(2+1)D. Both are built with the same weights from a preset and
timed in alternating rounds, in one process:

- a training step (forward, backward and Adam) at the preset's batch size and context;
- the frozen driver's forward at batch 64, as the explainer phase extracts its features.

    python -m benchmarks.driving_step --threads 1 2
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import torch
from torch import nn

from examples.driving.model.backbone import TemporalConv3d
from examples.driving.model.driving import DrivingModel, ModelConfig
from examples.driving.training.config import get_preset


def as_plain_conv3d(model: nn.Module) -> nn.Module:
    """A copy of ``model`` with every `TemporalConv3d` replaced by an ``nn.Conv3d`` holding its weights."""
    plain = copy.deepcopy(model)
    for module in list(plain.modules()):
        for name, child in module.named_children():
            if isinstance(child, TemporalConv3d):
                conv = nn.Conv3d(
                    child.in_channels, child.out_channels, child.kernel_size, child.stride, child.padding,
                    bias=False,
                )  # fmt: skip
                conv.weight = child.weight
                setattr(module, name, conv)
    return plain


def training_step(model: nn.Module, frames: torch.Tensor, blinker: torch.Tensor):
    optimizer = torch.optim.Adam(model.parameters())

    def step() -> None:
        outputs = model(frames, blinker)
        loss = outputs["trajectory"].square().mean() + outputs["logits"].logsumexp(-1).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return step


def extraction(model: nn.Module, frames: torch.Tensor, blinker: torch.Tensor):
    @torch.no_grad()
    def forward() -> None:
        model.driver(frames, blinker)

    return forward


def alternate(calls: dict[str, object], rounds: int, repeats: int) -> dict[str, float]:
    """Median seconds per call of each, over ``rounds`` rounds that time each in turn."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for call in calls.values():
        call()  # warm-up
    for _ in range(rounds):
        for name, call in calls.items():
            started = time.perf_counter()
            for _ in range(repeats):
                call()
            times[name].append((time.perf_counter() - started) / repeats)
    return {name: statistics.median(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="main", help="the sizes to time (default: the main job's)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    preset = get_preset(args.preset)
    world, batch = preset.world, preset.training.batch_size
    torch.manual_seed(0)
    ours = DrivingModel(preset.backbone, ModelConfig())
    plain = as_plain_conv3d(ours)
    shape = (3, world.context + 1, world.height, world.width)
    train_frames, train_blinker = torch.randn(batch, *shape), torch.zeros(batch, dtype=torch.long)
    test_frames, test_blinker = torch.randn(64, *shape), torch.zeros(64, dtype=torch.long)
    with torch.no_grad():
        ours.eval(), plain.eval()
        difference = (
            ours.driver(test_frames, test_blinker)["layer3"]
            - plain.driver(test_frames, test_blinker)["layer3"]
        )
        print(f"layer3 of the two formulations, largest difference: {difference.abs().max().item():.2e}")
    print(f"preset {preset.name}: frames {world.height}x{world.width}, {world.context + 1} per sample")
    cases = (
        ("training step", batch, training_step, (train_frames, train_blinker), 5, True),
        ("features", 64, extraction, (test_frames, test_blinker), 2, False),
    )
    for threads in args.threads:
        torch.set_num_threads(threads)
        parts = []
        for name, size, make, inputs, repeats, training in cases:
            ours.train(training), plain.train(training)
            times = alternate(
                {"ours": make(ours, *inputs), "plain": make(plain, *inputs)}, args.rounds, repeats
            )
            parts.append(
                f"{name} (batch {size}) {times['ours'] * 1e3:.0f} ms against {times['plain'] * 1e3:.0f} ms "
                f"({times['plain'] / times['ours']:.2f}x)"
            )
        print(f"{threads} thread(s): " + "; ".join(parts))


if __name__ == "__main__":
    main()
