"""Hostile calls of the token modules: broadcast masks, empty streams, masks of another batch, mixed
dtypes and misnamed errors; each works as the others do or is refused by name."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl

from .test_mult import make_mult, streams


def test_mult_takes_a_mask_shared_by_every_sample():
    mult = make_mult()
    inputs = streams()
    shared = torch.tensor([True, True, True, False, True, False])  # (T,), padding in the middle too
    got = mult(*inputs, masks=[shared, None, None])
    expected = mult(*inputs, masks=[shared.expand(3, 6), None, None])
    # float64, the same operations batched otherwise: a few units of 2^-52.
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)


def test_mult_takes_a_mask_with_more_leading_dims_than_its_streams():
    mult = make_mult()
    inputs = streams()
    masks = torch.ones(2, 3, 6, dtype=torch.bool)
    masks[1, :, 4:] = False
    got = mult(*inputs, masks=[masks, None, None])
    assert got.shape == (2, 3, 2)
    expected = [mult(*inputs), mult(*inputs, lengths=[torch.tensor([4, 4, 4]), None, None])]
    torch.testing.assert_close(got, torch.stack(expected), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("readout", ["last", "mean"])
def test_a_stream_of_no_tokens_is_an_absent_stream(readout):
    mult = make_mult(readout=readout)
    inputs = streams()
    empty = [inputs[0], inputs[1][:, :0], inputs[2]]
    got = mult(*empty)
    # The same as the stream fully masked: no token of it is real.
    expected = mult(*inputs, lengths=[None, torch.tensor([0, 0, 0]), None])
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)
    assert torch.isfinite(got).all()


def test_mults_lengths_errors_name_the_lengths():
    mult = make_mult()
    with pytest.raises(TypeError, match=r"MulT: lengths\[0\] must be an integer tensor"):
        mult(*streams(), lengths=[torch.tensor([1.0, 2.0, 3.0]), None, None])
    with pytest.raises(ValueError, match=r"MulT: lengths\[2\] must be in \[0, 5\]"):
        mult(*streams(), lengths=[None, None, torch.tensor([9, 2, 1])])
    with pytest.raises(ValueError, match=r"give masks\[1\] or lengths\[1\], not both"):
        mult(*streams(), masks=[None, torch.ones(3, 4, dtype=torch.bool), None],
             lengths=[None, torch.tensor([1, 2, 3]), None])  # fmt: skip


def test_self_attention_pools_mask_of_another_batch_is_named():
    pool = fl.SelfAttentionPool(3, glimpses=2, hidden=4, output_dim=5)
    with pytest.raises(ValueError, match=r"SelfAttentionPool: mask of shape \(3, 5\) does not broadcast with the tokens: its leading dims \(3,\) against \(2,\)"):  # fmt: skip
        pool(torch.randn(2, 5, 3), torch.ones(3, 5, dtype=torch.bool))


def _token_modules():
    torch.manual_seed(0)
    x, y = torch.randn(2, 5, 3), torch.randn(2, 6, 4)
    return {
        "BAN": (fl.BAN(3, 4, glimpses=2, hidden=2, k=2, k_pool=2), (x, y), "x"),
        "BilinearAttention": (fl.BilinearAttention(3, 4, glimpses=2, hidden=2, k=2), (x, y), "x"),
        "CrossAttention": (fl.CrossAttention(3, 4, dim=4, heads=2, layers=1), (x, y), "x"),
        "CoAttention": (fl.CoAttention(3, 4, dim=4, heads=2, layers=1), (x, y), "x"),
        "AttentionPool": (fl.AttentionPool(3, 4, glimpses=2, fusion="mlb", mm_dim=6), (x[:, 0], y), "query"),
        "SelfAttentionPool": (fl.SelfAttentionPool(3, glimpses=2, hidden=4, output_dim=5), (x,), "tokens"),
        "MulT": (fl.MulT((3, 4), 2, dim=4, heads=2, layers=1), (x, y), r"inputs\[0\]"),
    }


@pytest.mark.parametrize("name", sorted(_token_modules()))
def test_a_token_set_of_another_dtype_is_named_with_the_fix(name):
    module, inputs, first = _token_modules()[name]
    with pytest.raises(TypeError, match=rf"{name}: {first} has dtype torch.float64, the token module's parameters torch.float32; convert the inputs \(x.to\(torch.float32\)\) or the token module \(module.to\(torch.float64\)\)"):  # fmt: skip
        module(inputs[0].double(), *inputs[1:])
    module(*inputs)  # the same call in the module's dtype runs


def test_every_token_module_is_in_the_dtype_table():
    from fusionlib.tokens import TokenModule

    assert set(_token_modules()) == set(TokenModule.classes)


@pytest.mark.parametrize("name", ["CrossAttention", "CoAttention", "MulT"])
def test_second_derivatives_under_torchs_math_attention_match_the_written_out_scores(name):
    from torch.nn.attention import SDPBackend, sdpa_kernel

    torch.manual_seed(0)
    module = (
        {
            "CrossAttention": lambda: fl.CrossAttention(3, 4, dim=4, heads=2, layers=2, dropout=0.0),
            "CoAttention": lambda: fl.CoAttention(3, 4, dim=4, heads=2, layers=1, dropout=0.0),
            "MulT": lambda: make_mult(),
        }[name]()
        .double()
        .eval()
    )
    x = torch.randn(2, 5, 3 if name != "MulT" else 7, dtype=torch.float64)
    y = torch.randn(2, 6, 4 if name != "MulT" else 5, dtype=torch.float64)
    y_mask = torch.tensor([[1, 1, 0, 1, 1, 1], [1, 0, 0, 0, 0, 0]], dtype=torch.bool)

    def second(maps: bool) -> torch.Tensor:
        leaf = x.clone().requires_grad_()
        if name == "MulT":
            out = module(leaf, y, torch.randn(2, 4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)),
                         masks=[None, y_mask, None], return_attention=maps)  # fmt: skip
        else:
            out = module(leaf, y, None, y_mask, return_attention=maps)
        out = out[0] if isinstance(out, tuple) else out
        (grad,) = torch.autograd.grad(out.pow(2).sum(), leaf, create_graph=True)
        return torch.autograd.grad(grad.pow(2).sum() + grad.sum(), leaf)[0]

    with sdpa_kernel(SDPBackend.MATH):
        through_sdpa = second(maps=False)
    # Asking for the maps writes the scores out (softmax(QKᵀ)V): every derivative is autograd's own.
    written_out = second(maps=True)
    assert written_out.abs().max() > 1e-8  # a second derivative far above float64 rounding
    torch.testing.assert_close(through_sdpa, written_out, rtol=1e-9, atol=1e-12)
