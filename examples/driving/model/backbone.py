"""R(2+1)D video backbone in plain PyTorch, returning its intermediate activations.

Axis legend: ``b`` batch, ``c`` channels, ``t`` time, ``h`` height, ``w`` width.

The architecture follows Tran et al. (2018) as torchvision's ``r2plus1d_18`` builds it (which the BEEF code
uses): a (2+1)D stem, then four stages of residual blocks whose 3-D convolutions are factorised into a
spatial ``1x3x3`` and a temporal ``3x1x1`` convolution. The number of intermediate channels of a factorised
convolution is chosen so that it has as many parameters as the full ``3x3x3`` one it replaces:
``mid = floor(27·in·out / (9·in + 3·out))``; like torchvision, both convolutions of a block use the value
computed from (in, out) of the block.

The temporal ``3x1x1`` convolutions run as 2-D convolutions over ``(t, h·w)``, the same sums: with so
few channels oneDNN's 3-D kernels are slower, backward most of all (a training step of the ``main``
preset is 1.07x as fast at one thread and 1.08x to 1.34x at two, against ``nn.Conv3d``; the features'
forward, channels last, 0.95x to 1.07x, on a par: ``python -m benchmarks.driving_step``, two runs at one
thread and three at two).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

LAYER_NAMES = ("stem", "layer1", "layer2", "layer3", "layer4")


@dataclass(frozen=True)
class BackboneSpec:
    """Sizes of an R(2+1)D network: channels of the stem and of each stage, blocks per stage, and
    whether a ``1x3x3`` max-pool of stride 2 follows the stem (``stem_pool``: as in 2-D ResNets, so the
    stages work at a quarter of the frame's size; torchvision's video ResNets have none)."""

    stem_mid: int
    widths: tuple[int, int, int, int]
    blocks: tuple[int, int, int, int]
    stem_pool: bool = False

    def layer_dims(self) -> dict[str, int]:
        """Channels of each exposed activation (the dim of its pooled vector)."""
        return dict(zip(LAYER_NAMES, (self.widths[0], *self.widths)))


def factorized_mid_channels(in_channels: int, out_channels: int) -> int:
    """Channels between the spatial and temporal convs so the pair matches a 3x3x3 conv's parameters."""
    return (in_channels * out_channels * 27) // (in_channels * 9 + out_channels * 3)


def temporal_convolution(
    x: torch.Tensor, weight: torch.Tensor, stride: int = 1, padding: int = 0
) -> torch.Tensor:
    """A ``(k, 1, 1)`` convolution over time, as a 2-D one on ``(t, h·w)`` (no copy of ``x``).

    Shape: ``x (b, c_in, t, h, w)``, ``weight (c_out, c_in, k, 1, 1)`` -> ``(b, c_out, t', h, w)`` with
    ``t' = (t + 2·padding - k) // stride + 1``.
    """
    b, c, t, h, w = x.shape
    planes = F.conv2d(x.reshape(b, c, t, h * w), weight.flatten(3), stride=(stride, 1), padding=(padding, 0))
    return planes.reshape(b, weight.shape[0], planes.shape[2], h, w)


class TemporalConv3d(nn.Conv3d):
    """``nn.Conv3d`` with a ``(k, 1, 1)`` kernel and no bias, computed by `temporal_convolution` (the
    parameters and the state dict are the ``Conv3d``'s)."""

    def __init__(self, in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> None:
        super().__init__(
            in_channels, out_channels, (kernel, 1, 1), (stride, 1, 1), (kernel // 2, 0, 0), bias=False
        )
        self.temporal_stride, self.temporal_padding = stride, kernel // 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return temporal_convolution(x, self.weight, self.temporal_stride, self.temporal_padding)


class Conv2Plus1d(nn.Sequential):
    """Spatial ``1x3x3`` conv, BN, ReLU, temporal ``3x1x1`` conv: a factorised ``3x3x3`` convolution."""

    def __init__(self, in_channels: int, out_channels: int, mid_channels: int, stride: int = 1) -> None:
        super().__init__(
            nn.Conv3d(in_channels, mid_channels, (1, 3, 3), (1, stride, stride), (0, 1, 1), bias=False),
            nn.BatchNorm3d(mid_channels),
            nn.ReLU(inplace=True),
            TemporalConv3d(mid_channels, out_channels, 3, stride),
        )


class BasicBlock(nn.Module):
    """Two (2+1)D convolutions with a residual connection (1x1x1 conv shortcut when the shape changes)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        mid = factorized_mid_channels(in_channels, out_channels)
        self.conv1 = nn.Sequential(
            Conv2Plus1d(in_channels, out_channels, mid, stride), nn.BatchNorm3d(out_channels), nn.ReLU(True)
        )
        self.conv2 = nn.Sequential(Conv2Plus1d(out_channels, out_channels, mid), nn.BatchNorm3d(out_channels))
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv3d(in_channels, out_channels, 1, stride, bias=False), nn.BatchNorm3d(out_channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.conv2(self.conv1(x)) + self.shortcut(x))


class R2Plus1D(nn.Module):
    """R(2+1)D backbone; ``forward`` returns the 5-D activations of the stem and the four stages.

    Args:
        spec: the network's sizes (see :data:`PRESET_BACKBONES`).

    Shape:
        - Input: ``(b, 3, t, h, w)`` normalised frames, oldest first.
        - Output: ``{"stem": (b, c0, t, h/2, w/2), "layer1": ..., "layer4": (b, c4, t/8, h/16, w/16)}``
          (each stride-2 stage rounds its sizes up); with ``spec.stem_pool``, ``layer1`` to ``layer4``
          are half as high and wide again (``layer4``: ``h/32, w/32``).
    """

    def __init__(self, spec: BackboneSpec) -> None:
        super().__init__()
        self.spec = spec
        first = spec.widths[0]
        self.stem = nn.Sequential(
            nn.Conv3d(3, spec.stem_mid, (1, 7, 7), (1, 2, 2), (0, 3, 3), bias=False),
            nn.BatchNorm3d(spec.stem_mid),
            nn.ReLU(True),
            TemporalConv3d(spec.stem_mid, first, 3),
            nn.BatchNorm3d(first),
            nn.ReLU(True),
        )
        stages = []
        in_channels = first
        for index, (width, count) in enumerate(zip(spec.widths, spec.blocks)):
            stride = 1 if index == 0 else 2
            blocks = [BasicBlock(in_channels, width, stride)]
            blocks += [BasicBlock(width, width, 1) for _ in range(count - 1)]
            stages.append(nn.Sequential(*blocks))
            in_channels = width
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.pool: nn.Module = (
            nn.MaxPool3d((1, 3, 3), (1, 2, 2), (0, 1, 1)) if spec.stem_pool else nn.Identity()
        )

    def forward(self, frames: torch.Tensor) -> dict[str, torch.Tensor]:
        activations = {"stem": self.stem(frames.contiguous(memory_format=frame_layout(self.training)))}
        x = self.pool(activations["stem"])
        for name in LAYER_NAMES[1:]:
            x = getattr(self, name)(x)
            activations[name] = x
        return activations


def frame_layout(training: bool) -> torch.memory_format:
    """The memory layout the backbone runs in, which its convolutions pass on to every layer: channels
    last, where oneDNN's convolutions and the max-pool are faster, except in training at more than one
    thread, where ATen's channels-last batch norm slows down instead of speeding up (the reduction of
    its statistics, which inference does not compute; ``python -m benchmarks.driving_step`` times a
    training step and the features on both)."""
    if training and torch.get_num_threads() > 1:
        return torch.contiguous_format
    return torch.channels_last_3d


def pool_activations(activations: dict[str, torch.Tensor], names: Sequence[str]) -> dict[str, torch.Tensor]:
    """Space-time average pooling of 5-D activations: ``(b, c, t, h, w) -> (b, c)`` (the paper's $v_t^L$)."""
    return {name: activations[name].mean(dim=(2, 3, 4)) for name in names}


def spatial_maps(activations: dict[str, torch.Tensor], names: Sequence[str]) -> dict[str, torch.Tensor]:
    """Each named activation averaged over time, ``(b, c, t, h, w) -> (b, c, h, w)``, as ``"{name}_map"``:
    the positions an attention can weigh (their space average is `pool_activations`' vector)."""
    return {f"{name}_map": activations[name].mean(dim=2) for name in names}


def output_size(size: int, stages: int = 3, stem_pool: bool = False) -> int:
    """Size of one spatial axis after the stem, its pool (``stem_pool``) and ``stages`` stride-2 stages
    (each halves, rounding up)."""
    size = (size + 1) // 2
    for _ in range(stages + int(stem_pool)):
        size = (size + 1) // 2
    return size
