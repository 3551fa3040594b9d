"""The driving example's training step and feature extraction, side by side with the plain formulation.

The example's backbone computes its temporal ``3x1x1`` convolutions as 2-D convolutions over
``(t, h·w)`` (`examples.driving.model.backbone.TemporalConv3d`) and runs in the memory layout
`examples.driving.model.backbone.frame_layout` picks (channels last, but contiguous in training at
more than one thread); the plain formulation is ``nn.Conv3d``, as torchvision writes R(2+1)D,
on the frames as the example's data gives them (a channels-last view of its ``(t, h, w, 3)`` pixels).
Both are built with the same weights from a preset, with fused Adam as the example trains, and timed
in alternating rounds in one process, with a third: the example's backbone in the other layout.

- a training step (forward, backward and Adam) at the preset's batch size and context;
- the frozen driver's forward at batch 64, as the explainer phase extracts its features;
- a training batch's frames normalised (`examples.driving.data.samples.normalised_frames`) against
  the same formula in numpy, as the example computed it before.

    python -m benchmarks.driving_step --threads 1 2
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from examples.driving.data.samples import MEAN, STD, normalised_frames
from examples.driving.model import backbone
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


def in_layout(call: Callable[[], None], memory_format: torch.memory_format) -> Callable[[], None]:
    """``call`` with the example's backbone run in ``memory_format``, whatever `backbone.frame_layout`
    picks (the backbone looks it up at each forward)."""

    def run() -> None:
        chosen = backbone.frame_layout
        backbone.frame_layout = lambda training: memory_format
        try:
            call()
        finally:
            backbone.frame_layout = chosen

    return run


def training_step(model: nn.Module, frames: torch.Tensor, blinker: torch.Tensor):
    optimizer = torch.optim.Adam(model.parameters(), fused=True)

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


def numpy_frames(pixels: np.ndarray, valid: np.ndarray) -> torch.Tensor:
    """`normalised_frames` as numpy computes it: ``(pixel / 255 - MEAN) / STD``, 0 where not valid."""
    frames = (pixels.astype(np.float32) / 255.0 - MEAN) / STD
    frames *= valid[:, :, None, None, None]
    return torch.from_numpy(frames).permute(0, 4, 1, 2, 3)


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
    pixels = (world.context + 1, world.height, world.width, 3)  # as `DrivingData.batch` views them

    def frames(size: int) -> torch.Tensor:
        return torch.randn(size, *pixels).permute(0, 4, 1, 2, 3)

    train_frames, train_blinker = frames(batch), torch.zeros(batch, dtype=torch.long)
    test_frames, test_blinker = frames(64), torch.zeros(64, dtype=torch.long)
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
    generator = np.random.default_rng(0)
    batch_pixels = generator.integers(0, 256, (batch, *pixels), dtype=np.uint8)
    valid = np.ones((batch, world.context + 1), dtype=bool)
    valid[0, :-1] = False  # a sample at a drive's start
    for threads in args.threads:
        torch.set_num_threads(threads)
        parts = []
        for name, size, make, inputs, repeats, training in cases:
            ours.train(training), plain.train(training)
            chosen = backbone.frame_layout(training)
            channels_last = chosen == torch.channels_last_3d
            other_layout = torch.contiguous_format if channels_last else torch.channels_last_3d
            name_of_layout = "channels last" if channels_last else "contiguous"
            other = copy.deepcopy(ours)
            calls = {
                "ours": make(ours, *inputs),
                # torchvision's formulation takes the frames as they come: channels last here.
                "plain": in_layout(make(plain, *inputs), torch.channels_last_3d),
                "other layout": in_layout(make(other, *inputs), other_layout),
            }
            times = alternate(calls, args.rounds, repeats)
            parts.append(
                f"{name} (batch {size}): {times['ours'] * 1e3:.0f} ms ({name_of_layout}), plain "
                f"{times['plain'] * 1e3:.0f} ms ({times['plain'] / times['ours']:.2f}x), the other layout "
                f"{times['other layout'] * 1e3:.0f} ms ({times['other layout'] / times['ours']:.2f}x)"
            )
        times = alternate(
            {
                "ours": lambda: normalised_frames(batch_pixels, valid),
                "numpy": lambda: numpy_frames(batch_pixels, valid),
            },
            args.rounds,
            20,
        )
        parts.append(
            f"a batch's frames (batch {batch}): {times['ours'] * 1e3:.1f} ms, numpy {times['numpy'] * 1e3:.1f} ms "
            f"({times['numpy'] / times['ours']:.2f}x)"
        )
        print(f"{threads} thread(s): " + "; ".join(parts))


if __name__ == "__main__":
    main()
