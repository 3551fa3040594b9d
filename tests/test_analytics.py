"""Parameter counts and FLOPs: closed forms against the reference's formulas and against the modules."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

import fusionlib as fl

from .configs import SMALL, shared, three_inputs


def reference_sizes(dim, chunks):
    """block.bootstrap.pytorch's get_sizes_list: ceil-size chunks, the last one absorbing the rest."""
    size = math.ceil(dim / chunks)
    sizes = [size] * chunks
    sizes[-1] = size - (size * chunks - dim)
    return sizes


# The trainable-parameter formulas of block.bootstrap.pytorch (fusion_landscape.md §1.3), two inputs.
def reference_count(name, d0, d1, out, mm=None, chunks=None, rank=None, factor=None, shared=False, dims=None):
    k = 1 if shared else 2
    proj = (d0 + 1) * mm + (0 if shared else (d1 + 1) * mm) if mm else 0
    if name == "block":
        return proj + k * sum(rank * s * s + rank * s for s in reference_sizes(mm, chunks)) + (mm + 1) * out
    if name == "block_tucker":
        return proj + sum(s**3 + s for s in reference_sizes(mm, chunks)) + (mm + 1) * out
    if name == "mutan":
        return proj + k * (rank * mm * mm + rank * mm) + (mm + 1) * out
    if name == "tucker":
        return proj + mm**3 + mm + (mm + 1) * out
    if name in ("mlb", "linear_sum"):
        return proj + (mm + 1) * out
    if name == "mfb":
        return (d0 + 1) * factor * mm + (d1 + 1) * factor * mm + (mm + 1) * out
    if name == "mfh":
        return 2 * ((d0 + 1) * factor * mm + (d1 + 1) * factor * mm) + (2 * mm + 1) * out
    if name == "mcb":
        return (mm + 1) * out
    if name == "cat_mlp":
        widths = [d0 + d1, *dims, out]
        return sum((i + 1) * o for i, o in itertools.pairwise(widths))
    if name == "bilinear":
        return d0 * d1 * out + out
    raise AssertionError(name)


CASES = [
    ("block", (26, 256), 7, {"mm_dim": 256, "chunks": 5, "rank": 5}),
    ("block", (2400, 2048), 3000, {"mm_dim": 1600, "chunks": 18, "rank": 15}),
    ("block", (64, 64), 10, {"mm_dim": 100, "chunks": 7, "rank": 3, "shared": True}),
    ("block_tucker", (26, 256), 7, {"mm_dim": 256, "chunks": 5}),
    ("block_tucker", (2048, 2400), 3000, {"mm_dim": 1600, "chunks": 20}),
    ("mutan", (26, 256), 7, {"mm_dim": 1600, "rank": 15}),
    ("mutan", (32, 32), 7, {"mm_dim": 64, "rank": 5, "shared": True}),
    ("tucker", (26, 256), 7, {"mm_dim": 256}),
    ("mlb", (2048, 2400), 3000, {"mm_dim": 1200}),
    ("linear_sum", (26, 256), 7, {"mm_dim": 1200}),
    ("mfb", (2048, 2400), 3000, {"mm_dim": 1200, "factor": 2}),
    ("mfh", (2048, 2400), 3000, {"mm_dim": 1200, "factor": 2}),
    ("mcb", (2048, 2400), 3000, {"mm_dim": 16000}),
    ("cat_mlp", (2048, 2400), 3000, {"dimensions": (500, 500)}),
    ("bilinear", (26, 256), 7, {}),
]


@pytest.mark.parametrize(("name", "dims", "out", "hp"), CASES)
def test_closed_form_matches_the_reference_formula_and_the_module(name, dims, out, hp):
    cls = fl.get_fusion_class(name)
    expected = reference_count(
        name, *dims, out, mm=hp.get("mm_dim"), chunks=hp.get("chunks"), rank=hp.get("rank"),
        factor=hp.get("factor"), shared=hp.get("shared", False), dims=hp.get("dimensions"),
    )  # fmt: skip
    assert cls.num_parameters(dims, out, **hp) == expected
    assert fl.count_parameters(cls(dims, out, device="meta", **hp)) == expected


def test_the_numbers_of_the_beef_configuration():
    assert fl.BLOCK.num_parameters((26, 256), 7, mm_dim=256, chunks=5, rank=5) == 208_263
    assert fl.Bilinear.num_parameters((26, 256), 7) == 46_599
    assert fl.BLOCK.num_parameters((128, 512), 512, mm_dim=256, chunks=5, rank=5) == 429_696


def test_paper_vqa2_block_has_23_4_million_parameters():
    count = fl.BLOCK.num_parameters((4800, 4096), 3000, mm_dim=1600, chunks=18, rank=15)
    assert round(count / 1e6, 1) == 23.4


def test_tucker_default_is_small_and_the_reference_default_is_not():
    assert fl.Tucker.num_parameters((2048, 2400), 3000) < 30_000_000
    assert fl.Tucker.num_parameters((2048, 2400), 3000, mm_dim=1600) > 4_000_000_000


def test_count_parameters_counts_shared_weights_once_and_can_skip_frozen_ones():
    fusion = fl.BLOCK((8, 8), 3, mm_dim=12, chunks=2, rank=2, shared=True)
    assert fl.count_parameters(fusion) == fl.BLOCK.num_parameters(
        (8, 8), 3, mm_dim=12, chunks=2, rank=2, shared=True
    )
    fusion.linear_out.weight.requires_grad_(False)
    assert fl.count_parameters(fusion, trainable_only=True) == fl.count_parameters(fusion) - 12 * 3


def test_analytics_validate_like_the_constructor():
    with pytest.raises(ValueError, match="chunks must be at most mm_dim=4"):
        fl.BLOCK.num_parameters((3, 4), 2, mm_dim=4, chunks=5)
    with pytest.raises(TypeError, match=r"BLOCK: unknown option 'chunk' \(did you mean 'chunks'\?\)"):
        fl.BLOCK.flops((3, 4), 2, chunk=5)


def counted_flops(fusion, batch):
    inputs = [torch.randn(batch, d) for d in fusion.input_dims]
    with FlopCounterMode(display=False) as counter:
        fusion(*inputs)
    return counter.get_total_flops()


CONFIGS = [(name, SMALL[name]) for name in SMALL if name != "mcb"]
CONFIGS += [(name, three_inputs(name)) for name in ("block", "mutan", "mlb", "mfh", "cat_mlp")]
CONFIGS += [(name, shared(name)) for name in ("block", "mutan", "tucker")]
CONFIGS += [("block", {"input_dims": (26, 256), "output_dim": 7, "mm_dim": 256, "chunks": 5, "rank": 5})]


@pytest.mark.parametrize(("name", "config"), CONFIGS)
@pytest.mark.parametrize("batch", [1, 12])
def test_flops_match_what_torch_counts_in_the_forward(name, config, batch):
    # Every contraction of these fusions is a matmul that FlopCounterMode sees (no nn.Bilinear).
    cls = fl.get_fusion_class(name)
    fusion = cls(**config).eval()
    hp = {k: v for k, v in config.items() if k not in ("input_dims", "output_dim")}
    assert cls.flops(config["input_dims"], config["output_dim"], batch=batch, **hp) == counted_flops(
        fusion, batch
    )


def test_mcb_flops_add_the_fft_estimate_to_the_counted_linear_layer():
    fusion = fl.MCB((6, 9), 5, mm_dim=32)
    ffts = 3 * 2.5 * 32 * math.log2(32) * 4
    assert fl.MCB.flops((6, 9), 5, batch=4, mm_dim=32) == counted_flops(fusion, 4) + round(ffts)
