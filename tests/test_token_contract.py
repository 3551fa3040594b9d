"""The token contract on every token module (registry-driven), and on a module that breaks it."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import fusionlib as fl
from fusionlib.testing import TokenSpec, assert_token_contract
from fusionlib.tokens import TokenModule


def pair(call_name=None):
    def call(module, sets, masks):
        return module(sets[0], sets[1], masks[0], masks[1])

    return call


SPECS = {
    "AttentionPool": (
        lambda: fl.AttentionPool(3, 4, glimpses=2, fusion="mlb", mm_dim=6),
        TokenSpec((3, 4), lambda m, s, k: m(s[0][:, 0], s[1], k[1]), (None,),
                  maps=lambda m, s, k: m.attention(s[0][:, 0], s[1], k[1]), maps_over=1,
                  lengths=(1, 6)),  # set 0 is the query vector: one token, always real
    ),
    "BilinearAttention": (
        lambda: fl.BilinearAttention(3, 4, glimpses=2, hidden=2, k=2),
        TokenSpec((3, 4), pair(), ((0, 1),)),
    ),
    "BAN": (lambda: fl.BAN(3, 4, glimpses=2, hidden=2, k=2, k_pool=2), TokenSpec((3, 4), pair(), (1,))),
    "CrossAttention": (
        lambda: fl.CrossAttention(3, 4, dim=4, heads=2, layers=2, dropout=0.0, positions=True),
        TokenSpec((3, 4), pair(), (0,)),
    ),
    "CoAttention": (
        lambda: fl.CoAttention(3, 4, dim=4, heads=2, layers=2, dropout=0.0, layernorm="mcan"),
        TokenSpec((3, 4), pair(), (0, 1)),
    ),
    "SelfAttentionPool": (
        lambda: fl.SelfAttentionPool(3, glimpses=2, hidden=4, output_dim=5, dropout=0.0),
        TokenSpec((3,), lambda m, s, k: m(s[0], k[0]), (None,), maps=lambda m, s, k: m.attention(s[0], k[0])),
    ),
    "MulT": (
        lambda: fl.MulT((3, 4, 2), 2, dim=4, heads=2, layers=1, dropout=0.0, embed_dropout=0.0,
                        attention_dropout=0.0, memory_attention_dropout=0.0),
        TokenSpec((3, 4, 2), lambda m, s, k: m(*s, masks=k), (None,)),
    ),
}  # fmt: skip


# DrugBAN's shared layer is a second path through BAN: the contract runs it too.
VARIANTS = {
    "BAN shared (DrugBAN)": (
        lambda: fl.BAN(3, 4, glimpses=2, hidden=2, k=2, shared=True, batch_norm=True, softmax="none"),
        TokenSpec((3, 4), pair(), (None,)),
    ),
}


def test_every_registered_token_module_has_a_contract_spec():
    assert set(SPECS) == set(TokenModule.classes)


@pytest.mark.parametrize("name", sorted(SPECS) + sorted(VARIANTS))
def test_token_contract(name):
    torch.manual_seed(0)
    factory, spec = {**SPECS, **VARIANTS}[name]
    assert_token_contract(factory(), spec)


class AveragesThePadding(nn.Module):
    """A pooling that ignores its mask, as peers that infer masks do: the contract must reject it."""

    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(3, 2)

    def forward(self, tokens, mask=None):
        return self.linear(tokens).mean(-2)


class FillsWithMinusInfinity(nn.Module):
    """A masked softmax with -inf fill: an empty row is NaN."""

    def forward(self, tokens, mask=None):
        scores = tokens.sum(-1)
        if mask is not None:
            scores = scores.masked_fill(~mask.bool(), float("-inf"))
        return (torch.softmax(scores, -1).unsqueeze(-1) * torch.nan_to_num(tokens)).sum(-2)


def test_the_contract_rejects_a_module_that_lets_padding_in():
    spec = TokenSpec((3,), lambda m, s, k: m(s[0], k[0]), (None,))
    with pytest.raises(AssertionError, match="changed when the padding held"):
        assert_token_contract(AveragesThePadding(), spec)
    with pytest.raises(AssertionError, match="not finite when set 0 has no real token"):
        assert_token_contract(FillsWithMinusInfinity(), spec, skip=["padding_invariance"])
    with pytest.raises(ValueError, match="unknown checks in skip"):
        assert_token_contract(AveragesThePadding(), spec, skip=["padding"])


class MasksAfterProjecting(nn.Module):
    """Projects the tokens, then zeroes the padding: the outputs are right, the weights' gradients NaN
    when the padding is."""

    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(3, 2)

    def forward(self, tokens, mask):
        projected = torch.where(mask[..., None], self.linear(tokens), 0)
        return projected.sum(-2) / mask.sum(-1, keepdim=True).clamp_min(1)


class ReadsTheMaskAsALength(nn.Module):
    """Takes the first ``mask.sum()`` tokens: right only when the padding is at the end."""

    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(3, 2)

    def forward(self, tokens, mask):
        counts = mask.sum(-1, keepdim=True)
        first = torch.arange(tokens.shape[-2]) < counts
        pooled = torch.where(first[..., None], torch.nan_to_num(tokens), 0).sum(-2) / counts.clamp_min(1)
        return self.linear(pooled)


def test_the_contract_rejects_padding_that_reaches_the_weights_gradients():
    spec = TokenSpec((3,), lambda m, s, k: m(s[0], k[0]), (None,))
    with pytest.raises(AssertionError, match=r"parameter 'linear.weight' got another gradient .* nan"):
        assert_token_contract(MasksAfterProjecting(), spec)


def test_the_contract_rejects_a_module_that_only_works_with_right_padding():
    spec = TokenSpec((3,), lambda m, s, k: m(s[0], k[0]), (None,))
    with pytest.raises(AssertionError):
        assert_token_contract(ReadsTheMaskAsALength(), spec)


def test_the_contract_batch_pads_the_first_slot_and_the_middle():
    from fusionlib.testing.token_contract import _row_masks

    masks = _row_masks(7)
    assert masks[:, 0].tolist() == [True, True, True, False]  # a row whose first slot is padding
    assert masks[3].tolist() == [False, True, True, False, True, True, False]
    assert masks[1].tolist() == [True, True, True, False, False, False, False]


def test_mults_weights_get_finite_gradients_when_its_padding_is_nan():
    torch.manual_seed(0)
    mult = fl.MulT((3, 4, 2), 2, dim=4, heads=2, layers=1).double()
    masks = [torch.arange(n) < torch.tensor([[n], [2]]).flatten()[:, None] for n in (5, 6, 7)]
    streams = [torch.randn(2, n, d, dtype=torch.float64) for n, d in zip((5, 6, 7), (3, 4, 2))]
    poisoned = [torch.where(m[..., None], x, float("nan")) for x, m in zip(streams, masks)]
    mult(*poisoned, masks=masks).sum().backward()
    for name, parameter in mult.named_parameters():
        assert parameter.grad is None or torch.isfinite(parameter.grad).all(), name
