"""R(2+1)D shapes at both presets, against the conv arithmetic worked out in the BEEF code notes."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from examples.driving.model.backbone import (
    LAYER_NAMES,
    R2Plus1D,
    TemporalConv3d,
    factorized_mid_channels,
    frame_layout,
    output_size,
    pool_activations,
    temporal_convolution,
)
from examples.driving.training.config import get_preset
from fusionlib.testing.tolerances import fusion_terms, rounding_tolerance

# From the notes on the official code: a 3x21x90x160 clip through R(2+1)D-18.
PAPER_SHAPES = {
    "stem": (64, 21, 45, 80),
    "layer1": (64, 21, 45, 80),
    "layer2": (128, 11, 23, 40),
    "layer3": (256, 6, 12, 20),
    "layer4": (512, 3, 6, 10),
}
# torchvision's r2plus1d_18 has 31,505,325 parameters, of which its 512→400 classifier holds 205,200.
R2PLUS1D_18_BACKBONE_PARAMETERS = 31_505_325 - (512 * 400 + 400)


def test_mid_channels_match_the_parameter_budget_formula():
    assert factorized_mid_channels(64, 64) == (27 * 64 * 64) // (9 * 64 + 3 * 64) == 144
    assert factorized_mid_channels(64, 128) == 230


def test_paper_preset_has_the_r2plus1d_18_shapes_and_size():
    preset = get_preset("paper")
    with torch.device("meta"):
        network = R2Plus1D(preset.backbone)
        activations = network(
            torch.empty(2, 3, preset.world.context + 1, preset.world.height, preset.world.width)
        )
    assert {name: tuple(value.shape[1:]) for name, value in activations.items()} == PAPER_SHAPES
    assert sum(p.numel() for p in network.parameters()) == R2PLUS1D_18_BACKBONE_PARAMETERS
    assert preset.backbone.layer_dims() == {name: shape[0] for name, shape in PAPER_SHAPES.items()}


def test_tiny_preset_runs_and_pools_every_layer():
    preset = get_preset("tiny")
    network = R2Plus1D(preset.backbone).eval()
    frames = torch.randn(3, 3, preset.world.context + 1, preset.world.height, preset.world.width)
    activations = network(frames)
    pooled = pool_activations(activations, LAYER_NAMES)
    for name, dim in preset.backbone.layer_dims().items():
        assert activations[name].shape[:2] == (3, dim)
        torch.testing.assert_close(pooled[name], activations[name].mean(dim=(2, 3, 4)))
    assert activations["layer4"].shape[2:] == (2, 3, 4)
    # Samples are independent in eval mode: one clip alone gives the same features, up to the rounding of
    # other convolution kernels (the bound of float32 sums as long as the network's chain of fan-ins).
    tolerance = rounding_tolerance(torch.float32, terms=fusion_terms(network))
    tolerance.assert_close(network(frames[:1])["layer4"], activations["layer4"][:1], "one clip alone")


def brute_force_max_pool(x: torch.Tensor) -> torch.Tensor:
    """``1x3x3`` windows of stride 2, padded by 1 (padding never wins), each maximum taken one by one."""
    b, c, t, h, w = x.shape
    out = torch.empty(b, c, t, (h + 1) // 2, (w + 1) // 2, dtype=x.dtype)
    for i in range(out.shape[3]):
        for j in range(out.shape[4]):
            rows = slice(max(2 * i - 1, 0), min(2 * i + 2, h))
            columns = slice(max(2 * j - 1, 0), min(2 * j + 2, w))
            out[..., i, j] = x[..., rows, columns].amax(dim=(-2, -1))
    return out


def test_the_stem_pool_halves_the_stages_maps_with_a_3x3_max():
    preset = get_preset("main")
    assert preset.backbone.stem_pool
    network = R2Plus1D(preset.backbone).double().eval()
    frames = torch.randn(2, 3, preset.world.context + 1, preset.world.height, preset.world.width).double()
    activations = network(frames)
    sizes = {name: tuple(value.shape[2:]) for name, value in activations.items()}
    # 36x64 frames: the stem halves them, its pool halves them again, each later stage halves (rounding up).
    assert sizes == {"stem": (5, 18, 32), "layer1": (5, 9, 16), "layer2": (3, 5, 8), "layer3": (2, 3, 4),
                     "layer4": (1, 2, 2)}  # fmt: skip
    assert (output_size(36, stem_pool=True), output_size(64, stem_pool=True)) == (2, 2)
    assert (output_size(36), output_size(64)) == (3, 4)
    layer1 = network.layer1(brute_force_max_pool(activations["stem"]))
    torch.testing.assert_close(activations["layer1"], layer1, rtol=0, atol=1e-12)
    without = R2Plus1D(dataclasses.replace(preset.backbone, stem_pool=False)).double().eval()
    without.load_state_dict(network.state_dict())  # the pool has no weights: the same state dict
    assert without(frames)["layer1"].shape[3:] == (18, 32)


def test_the_backbone_trains_contiguous_at_more_than_one_thread_and_runs_channels_last_otherwise():
    preset = get_preset("main")
    network = R2Plus1D(preset.backbone)
    pixels = torch.randn(2, preset.world.context + 1, preset.world.height, preset.world.width, 3)
    frames = pixels.permute(0, 4, 1, 2, 3)  # channels last, as `DrivingData.batch` views its pixels
    threads = torch.get_num_threads()
    outputs = {}
    try:
        for count in (1, 2):
            torch.set_num_threads(count)
            assert frame_layout(False) == torch.channels_last_3d
            assert frame_layout(True) == (torch.channels_last_3d if count == 1 else torch.contiguous_format)
            for training in (True, False):
                network.train(training)
                with torch.no_grad():
                    outputs[count, training] = network(frames)
    finally:
        torch.set_num_threads(threads)
    for (count, training), activations in outputs.items():
        contiguous = training and count > 1
        assert activations["layer3"].is_contiguous() == contiguous, (count, training)
        assert activations["layer3"].is_contiguous(memory_format=torch.channels_last_3d) != contiguous
    # The same network either way, up to the rounding of other convolution kernels.
    tolerance = rounding_tolerance(torch.float32, terms=fusion_terms(network))
    for name in LAYER_NAMES:
        tolerance.assert_close(outputs[1, True][name], outputs[2, True][name], f"{name} in the two layouts")


def test_a_preset_whose_frames_are_too_small_is_refused():
    with pytest.raises(ValueError, match="frames of 16x16 pixels"):
        get_preset("tiny").replace(height=16, width=16)
    with pytest.raises(ValueError, match="32x reduction; use frames of at least 33x33"):
        get_preset("main").replace(height=32)
    assert get_preset("main").replace(height=33).world.height == 33
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        get_preset("huge")


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("frames", [4, 5, 9])
def test_the_temporal_convolution_is_the_3d_one_forward_and_backward(stride, frames):
    generator = torch.Generator().manual_seed(frames)
    x = torch.randn(2, 5, frames, 3, 4, dtype=torch.float64, generator=generator, requires_grad=True)
    weight = torch.randn(7, 5, 3, 1, 1, dtype=torch.float64, generator=generator, requires_grad=True)
    ours = temporal_convolution(x, weight, stride, 1)
    reference = F.conv3d(x, weight, stride=(stride, 1, 1), padding=(1, 0, 0))
    assert ours.shape == reference.shape == (2, 7, (frames - 1) // stride + 1, 3, 4)
    torch.testing.assert_close(ours, reference, rtol=0, atol=1e-12)
    upstream = torch.randn_like(ours)
    ours_grads = torch.autograd.grad(ours, (x, weight), upstream)
    reference_grads = torch.autograd.grad(reference, (x, weight), upstream)
    for mine, theirs in zip(ours_grads, reference_grads):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-12)


def test_the_temporal_convolution_module_keeps_conv3d_parameters():
    ours = TemporalConv3d(4, 6, 3, stride=2)
    plain = torch.nn.Conv3d(4, 6, (3, 1, 1), (2, 1, 1), (1, 0, 0), bias=False)
    plain.load_state_dict(ours.state_dict())  # the same keys and shapes: old checkpoints load
    x = torch.randn(2, 4, 5, 3, 3, dtype=torch.float64)
    torch.testing.assert_close(ours.double()(x), plain.double()(x), rtol=0, atol=1e-12)
