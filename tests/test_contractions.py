"""The memory-lean bilinear contraction: values, gradients (first and second order), tiling, memory."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl
from fusionlib import _contractions
from fusionlib._contractions import GroupedBilinear, grouped_bilinear_contraction
from fusionlib.bench.memory import saved_for_backward


def operands(batch=5, groups=2, left=3, right=4, out=6):
    x = torch.randn(batch, groups, left, dtype=torch.float64, requires_grad=True)
    y = torch.randn(batch, groups, right, dtype=torch.float64, requires_grad=True)
    w = torch.randn(groups, out, left, right, dtype=torch.float64, requires_grad=True)
    return x, y, w


def test_values_match_the_einsum_of_the_definition():
    x, y, w = operands()
    expected = torch.einsum("bgi,goij,bgj->bgo", x, w, y)
    torch.testing.assert_close(GroupedBilinear.apply(x, y, w), expected)


def test_first_and_second_order_gradients():
    x, y, w = operands()
    assert torch.autograd.gradcheck(GroupedBilinear.apply, (x, y, w))
    assert torch.autograd.gradgradcheck(GroupedBilinear.apply, (x, y, w))


def test_batch_tiles_give_the_same_values_and_gradients(monkeypatch):
    x, y, w = operands(batch=7)
    whole = GroupedBilinear.apply(x, y, w)
    grads = torch.autograd.grad(whole.sum(), (x, y, w))
    monkeypatch.setattr(_contractions, "TILE_BYTES", 2 * 6 * 3 * 8 * 2)  # two rows per tile
    assert len(_contractions.batch_tiles(7, 2 * 6 * 3, 8)) == 4
    tiled = GroupedBilinear.apply(x, y, w)
    torch.testing.assert_close(tiled, whole)
    for expected, got in zip(grads, torch.autograd.grad(tiled.sum(), (x, y, w))):
        torch.testing.assert_close(got, expected)


def test_leading_dims_broadcast():
    x = torch.randn(4, 1, 2, 3, dtype=torch.float64)
    y = torch.randn(1, 5, 2, 4, dtype=torch.float64)
    w = torch.randn(2, 6, 3, 4, dtype=torch.float64)
    expected = torch.einsum("...gi,goij,...gj->...go", x, w, y)
    torch.testing.assert_close(grouped_bilinear_contraction(x, y, w), expected)


def test_the_kernel_is_chosen_by_size_and_both_give_the_definitions_values():
    small, large = torch.zeros(2, 40, 40, 40), torch.zeros(2, 80, 80, 80)
    assert not _contractions.torch_bilinear_is_faster(1000, small)  # small cores stay batched
    assert not _contractions.torch_bilinear_is_faster(4, large)
    assert _contractions.torch_bilinear_is_faster(82, large)
    x = torch.randn(90, 2, 80, dtype=torch.float64)
    y = torch.randn(90, 2, 80, dtype=torch.float64)
    w = torch.randn(2, 80, 80, 80, dtype=torch.float64)
    expected = torch.einsum("bgi,goij,bgj->bgo", x, w, y)
    with torch.no_grad():
        torch.testing.assert_close(grouped_bilinear_contraction(x, y, w), expected)
        torch.testing.assert_close(grouped_bilinear_contraction(x[:3], y[:3], w), expected[:3])
    torch.testing.assert_close(GroupedBilinear.apply(x, y, w), expected)


def test_fusions_give_the_same_values_through_either_kernel():
    torch.manual_seed(0)
    fusion = fl.BlockTucker((30, 40), 5, mm_dim=160, chunks=2).double().eval()
    x, y = torch.randn(100, 30, dtype=torch.float64), torch.randn(100, 40, dtype=torch.float64)
    assert _contractions.torch_bilinear_is_faster(100, fusion.cores.weights[0])
    with torch.no_grad():
        fast = fusion(x, y)
    torch.testing.assert_close(fast, fusion(x, y))  # with grad: the autograd path


@pytest.mark.parametrize("fusion", ["bilinear", "tucker", "block_tucker"])
def test_full_cores_keep_no_intermediate_for_backward(fusion):
    settings = {
        "bilinear": {},
        "tucker": {"mm_dim": 32},
        "block_tucker": {"mm_dim": 32, "chunks": 2, "normalize": False},
    }[fusion]
    module = fl.create(fusion, (24, 40), 16, **settings)
    x, y = torch.randn(64, 24, requires_grad=True), torch.randn(64, 40, requires_grad=True)
    existing = [*module.parameters(), x, y]
    saved = saved_for_backward(lambda: module(x, y), existing)
    # What an autograd-recorded contraction would keep: the (batch, outputs, features) intermediate.
    mm = settings.get("mm_dim", 24)
    intermediate = 64 * 16 * mm * 4 if fusion == "bilinear" else 64 * mm * mm * 4 // settings.get("chunks", 1)
    assert saved < intermediate / 4, (saved, intermediate)
