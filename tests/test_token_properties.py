"""Hypothesis-drawn sizes for every registered token module: the token contract at each draw."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import fusionlib as fl
from fusionlib.testing import TokenSpec, assert_token_contract
from fusionlib.tokens import TokenModule


def pair(module, sets, masks):
    return module(sets[0], sets[1], masks[0], masks[1])


def builders(x_dim, y_dim, heads, glimpses):
    """Each registered token module at drawn sizes, with how to call it (``dim`` a multiple of ``heads``).
    At least 4 features per LayerNorm: over 2, a LayerNorm's output is +-1 whatever its input, and float64
    rounding is amplified past any fixed bound (3.6e-8 seen, rows alone against the batch)."""
    dim = 4 * heads
    return {
        "AttentionPool": (fl.AttentionPool(y_dim, x_dim, glimpses, fusion="mlb", mm_dim=3),
                          TokenSpec((y_dim, x_dim), lambda m, s, k: m(s[0][:, 0], s[1], k[1]), (None,))),
        "BilinearAttention": (fl.BilinearAttention(x_dim, y_dim, glimpses, hidden=2, k=2),
                              TokenSpec((x_dim, y_dim), pair, ((0, 1),))),
        "BAN": (fl.BAN(x_dim, y_dim, glimpses, hidden=2, k=2, k_pool=2), TokenSpec((x_dim, y_dim), pair, (1,))),
        "CrossAttention": (fl.CrossAttention(x_dim, y_dim, dim=dim, heads=heads, layers=1, dropout=0.0,
                                             positions=True, causal=True), TokenSpec((x_dim, y_dim), pair, (0,))),
        "CoAttention": (fl.CoAttention(x_dim, y_dim, dim=dim, heads=heads, layers=1, dropout=0.0),
                        TokenSpec((x_dim, y_dim), pair, (0, 1))),
        "SelfAttentionPool": (fl.SelfAttentionPool(x_dim, glimpses, hidden=3, output_dim=2, dropout=0.0),
                              TokenSpec((x_dim,), lambda m, s, k: m(s[0], k[0]), (None,))),
        "MulT": (fl.MulT((x_dim, y_dim), 2, dim=dim, heads=heads, layers=1, dropout=0.0, embed_dropout=0.0,
                         attention_dropout=0.0, memory_attention_dropout=0.0),
                 TokenSpec((x_dim, y_dim), lambda m, s, k: m(*s, masks=k), (None,))),
    }  # fmt: skip


def test_every_registered_token_module_is_drawn():
    assert set(builders(2, 3, 1, 1)) == set(TokenModule.classes)


@settings(max_examples=12, deadline=None)
@given(x_dim=st.integers(1, 5), y_dim=st.integers(1, 5), heads=st.integers(1, 3), glimpses=st.integers(1, 3),
       lengths=st.tuples(st.integers(1, 6), st.integers(1, 6)), name=st.sampled_from(sorted(TokenModule.classes)))  # fmt: skip
def test_the_token_contract_holds_at_drawn_sizes(x_dim, y_dim, heads, glimpses, lengths, name):
    torch.manual_seed(0)
    module, spec = builders(x_dim, y_dim, heads, glimpses)[name]
    count = len(spec.widths)
    if name == "AttentionPool":  # its first set is the query vector: one token, always real
        lengths = (1, lengths[1])
    spec = TokenSpec(spec.widths, spec.call, spec.token_axes, lengths=lengths[:count])
    assert_token_contract(module, spec)
