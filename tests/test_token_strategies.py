"""fusionlib.testing's token strategies: what they draw (masks, padding, empty rows), and the property test
they are for, run on the token modules."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import fusionlib as fl
from fusionlib.testing import TokenBatch, mask_forms, token_batches


@settings(max_examples=40, deadline=None)
@given(token_batches((3, 5), max_batch=4, max_tokens=7))
def test_right_padded_batches_put_the_real_tokens_first(batch):
    assert isinstance(batch, TokenBatch)
    for x, mask, width, count in zip(batch.sets, batch.masks, (3, 5), batch.lengths()):
        assert x.shape[:-1] == mask.shape
        assert x.shape[-1] == width
        assert mask.dtype == torch.bool
        slots = mask.shape[-1]
        assert torch.equal(mask, torch.arange(slots) < count[:, None])  # real tokens, then padding
    assert batch.sets[0].shape[0] == batch.sets[1].shape[0] <= 4


def test_the_draws_cover_empty_rows_and_scattered_padding():
    seen = {"empty": False, "scattered": False}

    @settings(max_examples=80, deadline=None)
    @given(token_batches((2,), padding="anywhere", max_tokens=5))
    def draw(batch):
        (mask,) = batch.masks
        seen["empty"] |= bool((~mask.any(-1)).any())
        right = torch.arange(mask.shape[-1]) < mask.sum(-1, keepdim=True)
        seen["scattered"] |= not torch.equal(mask, right)

    draw()
    assert seen == {"empty": True, "scattered": True}


@settings(max_examples=30, deadline=None)
@given(token_batches((2, 3), empty_rows=False, padding="anywhere", padding_value=float("nan")))
def test_without_empty_rows_every_row_has_a_real_token_and_padding_holds_the_value(batch):
    for x, mask in zip(batch.sets, batch.masks):
        assert bool(mask.any(-1).all())
        assert bool(torch.isnan(x[~mask]).all())
        assert bool(torch.isfinite(x[mask]).all())


@settings(max_examples=20, deadline=None)
@given(st.data(), token_batches((4,)))
def test_mask_forms_keep_the_values(data, batch):
    (mask,) = batch.masks
    form = data.draw(mask_forms(mask))
    assert torch.equal(form.bool(), mask)
    assert form.dtype in (torch.bool, torch.int64, torch.int32)


def test_the_strategies_name_their_argument_errors():
    with pytest.raises(ValueError, match=r"padding must be one of \('right', 'anywhere'\), got 'left'"):
        token_batches((2,), padding="left")
    with pytest.raises(ValueError, match=r"widths must be positive ints, one per set, got \[0\]"):
        token_batches((0,))
    with pytest.raises(TypeError, match=r"mask_forms: mask must be a bool tensor, got list"):
        mask_forms([True])


ATTENTION = fl.CrossAttention(6, 4, dim=8, heads=2, dropout=0.0).double().eval()


@settings(max_examples=25, deadline=None)
@given(token_batches((6, 4), padding="anywhere"), st.data())
def test_cross_attention_never_reads_padding_in_any_mask_form(batch, data):
    # The property the strategy is made for: other values in every padded slot, and a 0/1 mask, change no
    # real token's output by a bit.
    (x, context), (x_mask, context_mask) = batch.sets, batch.masks
    out = ATTENTION(x, context, x_mask, context_mask)
    again = ATTENTION(
        *batch.repadded(1e4, seed=1), data.draw(mask_forms(x_mask)), data.draw(mask_forms(context_mask))
    )
    assert torch.equal(out[x_mask], again[x_mask])
    assert bool((out[~x_mask] == 0).all())  # padded query rows are exactly 0
