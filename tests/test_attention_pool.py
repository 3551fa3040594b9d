"""AttentionPool: against a loop over samples, glimpses and valid tokens; padding; broadcasting; errors."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl
from fusionlib.attention import masked_softmax
from fusionlib.testing.tolerances import fusion_tolerance

QUERY, TOKEN, TOKENS, GLIMPSES = 5, 7, 6, 3


def make_pool(fusion="block", **options):
    torch.manual_seed(0)
    defaults = {"block": {"mm_dim": 12, "chunks": 3, "rank": 2}, "mlb": {"mm_dim": 8}}.get(fusion, {})
    return fl.AttentionPool(
        QUERY, TOKEN, glimpses=GLIMPSES, fusion=fusion, **{**defaults, **options}
    ).double()


def loop_reference(pool, query, tokens, mask):
    """Per sample and glimpse: softmax over the valid tokens only (scored one at a time), then their sum."""
    rows = []
    for q, ts, m in zip(query, tokens, mask):
        valid = [t for t, keep in zip(ts, m) if keep]
        if not valid:
            rows.append(torch.zeros(GLIMPSES * TOKEN, dtype=torch.float64))
            continue
        scores = torch.stack([pool.scorer(q, t) for t in valid])  # (valid, G)
        pooled = []
        for g in range(GLIMPSES):
            weights = torch.exp(scores[:, g] - scores[:, g].max())
            weights = weights / weights.sum()
            pooled.append(sum(w * t for w, t in zip(weights, valid)))
        rows.append(torch.cat(pooled))
    return torch.stack(rows)


def padded_batch():
    query = torch.randn(4, QUERY, dtype=torch.float64)
    tokens = torch.randn(4, TOKENS, TOKEN, dtype=torch.float64)
    lengths = torch.tensor([TOKENS, 3, 1, 0])
    mask = torch.arange(TOKENS) < lengths[:, None]
    return query, tokens, mask


@pytest.mark.parametrize("fusion", ["block", "mlb", "gmu"])
def test_pooling_matches_a_loop_over_samples_glimpses_and_valid_tokens(fusion):
    pool = make_pool(fusion)
    query, tokens, mask = padded_batch()
    torch.testing.assert_close(pool(query, tokens, mask=mask), loop_reference(pool, query, tokens, mask))


def test_integer_masks_and_lengths_mean_the_same_as_bool_masks():
    pool = make_pool()
    query, tokens, mask = padded_batch()
    expected = pool(query, tokens, mask=mask)
    torch.testing.assert_close(pool(query, tokens, mask=mask.long()), expected, rtol=0, atol=0)
    torch.testing.assert_close(pool(query, tokens, lengths=mask.sum(-1)), expected, rtol=0, atol=0)


def test_without_a_mask_every_token_counts():
    pool = make_pool()
    query, tokens, _ = padded_batch()
    everything = torch.ones(4, TOKENS, dtype=torch.bool)
    torch.testing.assert_close(pool(query, tokens), loop_reference(pool, query, tokens, everything))


def test_padding_gets_exactly_zero_weight_and_its_values_change_nothing():
    pool = make_pool()
    query, tokens, mask = padded_batch()
    weights = pool.attention(query, tokens, mask=mask)
    assert weights.shape == (4, GLIMPSES, TOKENS)
    assert torch.all(weights.transpose(1, 2)[~mask] == 0)
    torch.testing.assert_close(weights.sum(-1)[:3], torch.ones(3, GLIMPSES, dtype=torch.float64))
    garbage = tokens.clone()
    garbage[~mask] = float("nan")
    garbage[0, 0] = tokens[0, 0]  # a valid token stays as it was
    garbage.requires_grad_(True)
    out = pool(query, garbage, mask=mask)
    assert torch.equal(out, pool(query, tokens, mask=mask))
    out.sum().backward()
    assert torch.isfinite(garbage.grad).all()
    assert torch.all(garbage.grad[~mask] == 0)
    for parameter in pool.parameters():
        assert torch.isfinite(parameter.grad).all()


@pytest.mark.parametrize("fusion", ["block", "mlb", "mutan", "mcb", "linear_sum"])
def test_nan_or_a_huge_token_in_one_sample_changes_no_other_sample_by_a_single_bit(fusion):
    # A normalising scorer took its overflow-safe (differently rounded) path for the whole batch as soon
    # as one row's norm was not finite: other samples moved by 4.5e-8.
    options = (
        {"mm_dim": 40, "chunks": 4, "rank": 3} if fusion == "block" else {"mm_dim": 40, "normalize": True}
    )
    pool = make_pool(fusion, **options).float().eval()
    generator = torch.Generator().manual_seed(0)
    query, tokens = torch.randn(6, QUERY, generator=generator), torch.randn(6, 9, TOKEN, generator=generator)
    mask = torch.arange(9) < torch.tensor([9, 7, 5, 3, 1, 0])[:, None]
    with torch.no_grad():
        expected = pool(query, tokens, mask), pool.attention(query, tokens, mask)
        for value in (float("nan"), 1e30):
            hostile = tokens.clone()
            hostile[0, 2] = value  # a real token of sample 0
            out = pool(query, hostile, mask), pool.attention(query, hostile, mask)
            for got, want in zip(out, expected):
                assert torch.equal(got[1:], want[1:]), f"{value} in sample 0 changed the other samples"


def test_a_row_without_valid_tokens_pools_to_zeros_with_finite_gradients():
    pool = make_pool()
    query = torch.randn(2, QUERY, dtype=torch.float64, requires_grad=True)
    tokens = torch.randn(2, TOKENS, TOKEN, dtype=torch.float64, requires_grad=True)
    mask = torch.zeros(2, TOKENS, dtype=torch.bool)
    out = pool(query, tokens, mask=mask)
    assert torch.equal(out, torch.zeros_like(out))
    out.sum().backward()
    assert torch.isfinite(query.grad).all()
    assert torch.isfinite(tokens.grad).all()


def test_leading_dims_broadcast_between_query_tokens_and_mask():
    pool = make_pool()
    query = torch.randn(2, 1, QUERY, dtype=torch.float64)  # one query per outer row
    tokens = torch.randn(3, TOKENS, TOKEN, dtype=torch.float64)  # shared by the outer rows
    mask = torch.rand(2, 3, TOKENS) > 0.3
    out = pool(query, tokens, mask=mask)
    assert out.shape == (2, 3, GLIMPSES * TOKEN)
    for i in range(2):
        expected = loop_reference(pool, query[i].expand(3, QUERY), tokens, mask[i])
        torch.testing.assert_close(out[i], expected)


def test_unbatched_inputs():
    pool = make_pool()
    query, tokens, mask = padded_batch()
    torch.testing.assert_close(pool(query[1], tokens[1], mask=mask[1]), pool(query, tokens, mask=mask)[1])


def test_masked_softmax_against_its_definition():
    scores = torch.randn(4, 5, dtype=torch.float64)
    mask = torch.tensor(
        [[1, 1, 0, 1, 0], [0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool
    )
    expected = torch.exp(scores) * mask
    expected = expected / expected.sum(-1, keepdim=True).clamp_min(1e-300)
    torch.testing.assert_close(masked_softmax(scores, mask, dim=-1), expected)


def test_compiles_with_fullgraph():
    pool = make_pool().float()
    query, tokens, mask = (t.float() if t.is_floating_point() else t for t in padded_batch())
    compiled = torch.compile(pool, fullgraph=True)
    torch.testing.assert_close(compiled(query, tokens, mask=mask), pool(query, tokens, mask=mask))


def test_errors_name_the_argument_the_expected_and_the_received():
    pool = make_pool()
    query, tokens, mask = padded_batch()
    with pytest.raises(ValueError, match=r"query must have shape \(\*, query_dim=5\), got shape \(4, 4\)"):
        pool(query[:, :4], tokens, mask=mask)
    with pytest.raises(ValueError, match=r"tokens must have shape \(\*, T, token_dim=7\), got shape \(7,\)"):
        pool(query, tokens[0, 0], mask=mask)
    with pytest.raises(
        TypeError,
        match=r"mask must be a bool tensor or an integer tensor of 0 and 1 .* got dtype torch.float32",
    ):
        pool(query, tokens, mask=mask.float())
    with pytest.raises(ValueError, match=r"mask must hold only 0 and 1, got values \[0, 1, 3\]"):
        pool(query, tokens, mask=mask.long() * torch.tensor([1, 1, 3, 1, 1, 1]))
    with pytest.raises(ValueError, match=r"mask must have shape \(\*, 6\), got \(4, 5\)"):
        pool(query, tokens, mask=mask[:, :5])
    with pytest.raises(ValueError, match=r"glimpses must be"):
        fl.AttentionPool(QUERY, TOKEN, glimpses=0)
    with pytest.raises(ValueError, match=r"fusion='film' cannot score tokens: its output has 5 features"):
        fl.AttentionPool(QUERY, TOKEN, glimpses=2, fusion="film")
    with pytest.raises(ValueError, match=r"unknown fusion"):
        fl.AttentionPool(QUERY, TOKEN, fusion="nope")


@pytest.mark.parametrize("fusion", ["bilinear", "tucker", "block_tucker", "block"])
def test_an_autocast_training_step_gives_the_float32_gradients_within_bfloat16_rounding(fusion):
    # Bilinear, Tucker and BlockTucker scorers failed in backward under bf16 autocast ("expected scalar
    # type BFloat16 but found Float" in the bilinear contraction).
    options = {"mm_dim": 8} if fusion in ("tucker", "block_tucker") else {}
    if fusion in ("block", "block_tucker"):
        options.update(chunks=2)
    pool = make_pool(fusion, **options).float().train()
    query, tokens, mask = padded_batch()
    query, tokens = query.float(), tokens.float()

    def gradients(autocast):
        pool.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            loss = pool(query, tokens, mask).float().square().sum()
        loss.backward()
        return {name: p.grad.clone() for name, p in pool.named_parameters()}

    torch.manual_seed(0)
    expected = gradients(False)
    torch.manual_seed(0)
    got = gradients(True)
    for name, grad in got.items():
        assert grad.dtype == torch.float32, name
        assert torch.isfinite(grad).all(), name
    # Compared as one vector: a bias's gradient sums softmax gradients that cancel to near 0, so its own
    # magnitude is no scale for their rounding; every parameter's gradient is made of the same terms.
    flat = [torch.cat([g.flatten() for g in grads.values()]) for grads in (got, expected)]
    fusion_tolerance(pool.scorer, torch.bfloat16).assert_close(*flat, "the gradients under autocast")


def test_config_round_trips_with_a_name_and_with_a_built_scorer():
    from fusionlib.tokens import from_config

    query, tokens, mask = padded_batch()
    built = fl.MLB((QUERY, TOKEN), GLIMPSES, mm_dim=4).double()
    for pool in (make_pool(), fl.AttentionPool(QUERY, TOKEN, GLIMPSES, fusion=built)):
        rebuilt = from_config(pool.config()).double()
        assert rebuilt.config() == pool.config()
        rebuilt.load_state_dict(pool.state_dict())
        torch.testing.assert_close(rebuilt(query, tokens, mask), pool(query, tokens, mask), rtol=0, atol=0)
        assert pool.output_dim == GLIMPSES * TOKEN == pool(query, tokens, mask).shape[-1]


def test_an_absent_query_is_scored_as_the_fusion_scores_an_absent_input():
    pool = make_pool(missing_inputs=True)
    query, tokens, mask = padded_batch()
    with torch.no_grad():
        pool.scorer.placeholders["0"].normal_()  # a trained placeholder, not zeros
    absent = pool(None, tokens, mask)
    # The scorer itself, with the query absent: the reference the pooling must follow.
    scores = pool.scorer(None, torch.where(mask[..., None], tokens, 0))
    weights = (
        torch.softmax(torch.where(mask[..., None], scores, torch.finfo(scores.dtype).min), -2)
        * mask[..., None]
    )
    expected = torch.einsum("btg,btd->bgd", weights, torch.where(mask[..., None], tokens, 0)).flatten(-2)
    torch.testing.assert_close(absent, expected)
    present = torch.tensor([True, False, True, False])
    mixed = pool(torch.where(present[:, None], query, float("nan")), tokens, mask, present=present)
    torch.testing.assert_close(mixed[present], pool(query, tokens, mask)[present])
    torch.testing.assert_close(mixed[~present], absent[~present])
    with pytest.raises(ValueError, match=r"an absent query .* needs a scorer built with missing_inputs=True"):
        make_pool()(None, tokens, mask)
