"""Token dropout: which tokens it drops (against its probabilities), and that every token module reads
exactly the kept tokens in training and every token in evaluation."""

from __future__ import annotations

import math

import pytest
import torch

import fusionlib as fl
from fusionlib.tokens import _module, from_config
from fusionlib.tokens._dropout import drop_tokens

CPU = torch.device("cpu")


def lengths_mask(lengths, count):
    return torch.arange(count) < torch.as_tensor(lengths)[:, None]


def test_it_drops_at_the_rate_keeps_one_per_row_and_never_keeps_padding():
    torch.manual_seed(0)
    rows, count, rate = 4000, 12, 0.3
    real = torch.randint(0, count + 1, (rows,))
    mask = lengths_mask(real, count)
    kept = drop_tokens(mask, rate, (rows,), count, CPU)
    assert kept.dtype == torch.bool
    assert kept.shape == (rows, count)
    assert not (kept & ~mask).any(), "a padded token was kept"
    assert not kept[real == 0].any(), "an empty row gained a token"
    assert (kept.sum(-1)[real > 0] >= 1).all(), "a row lost all its real tokens"
    # Each real token survives with 1 - p; a row of n real tokens all dropped (p^n) keeps one.
    n = real.double()
    expected = (n * (1 - rate) + torch.where(n > 0, rate**n, 0)).sum().item()
    spread = math.sqrt((n * rate * (1 - rate)).sum().item())
    assert abs(kept.sum().item() - expected) < 5 * spread


def test_the_token_a_row_keeps_is_uniform_among_its_real_tokens():
    torch.manual_seed(1)
    rows = 20000
    kept = drop_tokens(lengths_mask(torch.full((rows,), 4), 6), 0.999, (rows,), 6, CPU)
    counts = kept.sum(0)
    assert counts[4:].sum() == 0
    share = rows / 4  # nearly every row is rescued, its token uniform over the 4 real ones
    assert ((counts[:4] - share).abs() < 5 * math.sqrt(rows * 0.25 * 0.75)).all(), counts


def test_each_sample_draws_its_own_tokens_where_the_mask_is_shared():
    pool = fl.SelfAttentionPool(3, token_dropout=0.5).train()
    torch.manual_seed(2)
    kept = pool.kept_tokens(torch.ones(10, dtype=torch.bool), (64,), 10, CPU)
    assert kept.shape == (64, 10)
    assert len({tuple(row.tolist()) for row in kept}) > 32


def test_evaluation_and_a_zero_rate_read_every_token():
    pool = fl.SelfAttentionPool(3, token_dropout=0.5)
    mask = lengths_mask([3, 1], 4)
    assert pool.eval().kept_tokens(mask, (2,), 4, CPU) is mask
    assert fl.SelfAttentionPool(3).train().kept_tokens(mask, (2,), 4, CPU) is mask


def test_the_option_is_checked_and_round_trips():
    with pytest.raises(ValueError, match=r"token_dropout must be in \[0, 1\), got 1.0"):
        fl.CrossAttention(4, 4, heads=2, token_dropout=1.0)
    for module in (
        fl.SelfAttentionPool(4, token_dropout=0.25),
        fl.AttentionPool(3, 4, fusion="mlb", mm_dim=4, token_dropout=0.25),
        fl.BilinearAttention(3, 4, glimpses=2, hidden=2, token_dropout=0.25),
        fl.BAN(3, 4, glimpses=2, hidden=2, token_dropout=0.25),
        fl.CrossAttention(4, 4, heads=2, token_dropout=0.25),
        fl.CoAttention(3, 4, dim=4, heads=2, layers=1, token_dropout=0.25),
        fl.MulT((3, 4), dim=4, heads=2, layers=1, token_dropout=0.25),
    ):
        assert module.config()["token_dropout"] == 0.25
        assert from_config(module.config()).token_dropout == 0.25
        assert "token_dropout=0.25" in repr(module)


@pytest.fixture
def fixed_draws(monkeypatch):
    """Replace the random draw by given kept masks (by token count), recording each call."""
    calls = []

    def install(kept_by_count):
        def draw(mask, rate, leading, count, device):
            calls.append(count)
            kept = kept_by_count[count]
            assert mask is None or not (kept & ~mask).any(), "the test's kept tokens must be real"
            return kept.expand(*leading, count)

        monkeypatch.setattr(_module, "drop_tokens", draw)
        return calls

    return install


def tokens(batch, count, width, seed):
    return torch.randn(
        batch, count, width, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)
    )


X_MASK = lengths_mask([6, 3, 0], 6)
X_KEPT = torch.tensor([[1, 0, 1, 1, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0]], dtype=torch.bool)
Y_MASK = lengths_mask([4, 4, 2], 4)
Y_KEPT = torch.tensor([[0, 1, 1, 0], [1, 0, 0, 1], [0, 1, 0, 0]], dtype=torch.bool)


@pytest.mark.parametrize("kind", ["self_attention_pool", "attention_pool"])
def test_a_pool_in_training_pools_exactly_the_kept_tokens(kind, fixed_draws):
    torch.manual_seed(0)
    if kind == "self_attention_pool":
        pool = fl.SelfAttentionPool(5, glimpses=2, hidden=4, output_dim=3, dropout=0.0, token_dropout=0.5)
        query = None
    else:
        pool = fl.AttentionPool(4, 5, glimpses=2, fusion="mlb", mm_dim=6, token_dropout=0.5)
        query = tokens(3, 1, 4, seed=3)[:, 0]
    pool = pool.double().train()
    calls = fixed_draws({6: X_KEPT})
    x = tokens(3, 6, 5, seed=1).requires_grad_()

    def call(module, mask):
        return module(x, mask) if query is None else module(query, x, mask)

    trained = call(pool, X_MASK)
    assert calls == [6]
    reference = call(pool.eval(), X_KEPT)
    torch.testing.assert_close(trained, reference, rtol=1e-12, atol=1e-12)
    (gradient,) = torch.autograd.grad(trained.sum(), x)
    assert (gradient[~X_KEPT] == 0).all(), "a dropped token reached the output"
    assert (gradient[X_KEPT].abs().sum(-1) > 0).all()


def test_bilinear_attention_maps_cover_the_kept_pairs(fixed_draws):
    torch.manual_seed(0)
    attention = fl.BilinearAttention(5, 4, glimpses=2, hidden=3, k=2, token_dropout=0.5).double().train()
    fixed_draws({6: X_KEPT, 4: Y_KEPT})
    x, y = tokens(3, 6, 5, seed=1), tokens(3, 4, 4, seed=2)
    maps = attention(x, y, X_MASK, Y_MASK)
    torch.testing.assert_close(maps, attention.eval()(x, y, X_KEPT, Y_KEPT), rtol=1e-12, atol=1e-12)
    kept_pairs = (X_KEPT[:, :, None] & Y_KEPT[:, None, :]).unsqueeze(1)
    assert (maps[~kept_pairs.expand_as(maps)] == 0).all()


def test_ban_pools_over_the_kept_pairs_and_still_updates_every_real_token(fixed_draws):
    torch.manual_seed(0)
    ban = fl.BAN(5, 4, glimpses=2, hidden=3, k=2, k_pool=2, token_dropout=0.5).double().train()
    fixed_draws({6: X_KEPT, 4: Y_KEPT})
    x, y = tokens(3, 6, 5, seed=1), tokens(3, 4, 4, seed=2)
    out, maps = ban(x, y, X_MASK, Y_MASK, return_attention=True)
    reference, reference_maps = ban.eval()(x, y, X_KEPT, Y_KEPT, return_attention=True)
    torch.testing.assert_close(maps, reference_maps, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out[Y_KEPT], reference[Y_KEPT], rtol=1e-12, atol=1e-12)
    # Every glimpse adds one vector to each real token of its row: the dropped ones get it too.
    update = out - y
    for row in range(3):
        expected = update[row, Y_KEPT[row]][0]
        torch.testing.assert_close(update[row, Y_MASK[row]], expected.expand(int(Y_MASK[row].sum()), 4))
    assert (out[~Y_MASK] == 0).all()


def test_cross_attention_reads_the_kept_context_and_every_query_comes_out(fixed_draws):
    torch.manual_seed(0)
    cross = fl.CrossAttention(5, 4, dim=6, heads=2, layers=2, dropout=0.0, token_dropout=0.5).double().train()
    fixed_draws({4: Y_KEPT})
    x, context = tokens(3, 6, 5, seed=1), tokens(3, 4, 4, seed=2)
    trained = cross(x, context, X_MASK, Y_MASK)
    torch.testing.assert_close(trained, cross.eval()(x, context, X_MASK, Y_KEPT), rtol=1e-12, atol=1e-12)


def test_self_attention_drops_keys_not_queries(fixed_draws):
    torch.manual_seed(0)
    encoder = fl.CrossAttention(6, 6, heads=2, layers=1, dropout=0.0, token_dropout=0.5).double().train()
    fixed_draws({6: X_KEPT})
    x = tokens(3, 6, 6, seed=1)
    trained = encoder(x, None, X_MASK)
    # One layer: attending over x's kept tokens as a separate context is the same computation.
    torch.testing.assert_close(trained, encoder.eval()(x, x, X_MASK, X_KEPT), rtol=1e-12, atol=1e-12)
    dropped_real = X_MASK & ~X_KEPT
    assert (trained[dropped_real].abs().sum(-1) > 0).all(), "a dropped query lost its output"


def test_co_attention_reads_the_kept_tokens_of_both_sets(fixed_draws):
    torch.manual_seed(0)
    mcan = fl.CoAttention(5, 4, dim=6, heads=2, layers=2, dropout=0.0, token_dropout=0.5).double().train()
    calls = fixed_draws({6: X_KEPT, 4: Y_KEPT})
    x, y = tokens(3, 6, 5, seed=1), tokens(3, 4, 4, seed=2)
    x_out, y_out, maps = mcan(x, y, X_MASK, Y_MASK, return_attention=True)
    assert sorted(calls) == [4, 6], "one draw per set, for all the layers"
    x_ref, y_ref = mcan.eval()(x, y, X_KEPT, Y_KEPT)
    torch.testing.assert_close(x_out[X_KEPT], x_ref[X_KEPT], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(y_out[Y_KEPT], y_ref[Y_KEPT], rtol=1e-12, atol=1e-12)
    assert (x_out[X_MASK & ~X_KEPT].abs().sum(-1) > 0).all()
    assert (x_out[~X_MASK] == 0).all()
    for name, keys in (("x_self", X_KEPT), ("y_self", Y_KEPT), ("y_guided", X_KEPT)):
        for weights in maps[name]:  # (B, heads, queries, keys)
            assert (weights.transpose(1, 3)[~keys] == 0).all(), name


def test_mult_draws_once_per_stream_and_every_encoder_reads_that_draw(fixed_draws):
    torch.manual_seed(0)
    options = {"dim": 4, "heads": 2, "layers": 1, "memory_layers": 1, "attention_dropout": 0.0,
               "memory_attention_dropout": 0.0, "dropout": 0.0, "embed_dropout": 0.0}  # fmt: skip
    mult = fl.MulT((5, 4, 3), token_dropout=0.5, **options).double().train()
    z_kept = torch.tensor([[1, 1, 0], [0, 1, 1], [1, 0, 0]], dtype=torch.bool)
    calls = fixed_draws({6: X_KEPT, 4: Y_KEPT, 3: z_kept})
    streams = tokens(3, 6, 5, seed=1), tokens(3, 4, 4, seed=2), tokens(3, 3, 3, seed=3)
    masks = [X_MASK, Y_MASK, None]
    _, maps = mult(*streams, masks=masks, return_attention=True)
    assert sorted(calls) == [3, 4, 6]
    kept = [X_KEPT, Y_KEPT, z_kept]
    for name, layers in maps.items():
        source = int(name.split("<-")[-1])
        for weights in layers:  # (B, heads, queries, keys)
            columns = weights.sum((1, 2))
            assert (columns[~kept[source]] == 0).all(), name
    # Evaluation reads every real token: the weights of a module without token dropout.
    plain = fl.MulT((5, 4, 3), **options).double().eval()
    plain.load_state_dict(mult.state_dict())
    torch.testing.assert_close(
        mult.eval()(*streams, masks=masks), plain(*streams, masks=masks), rtol=0, atol=0
    )


def test_in_training_the_draws_are_random_and_change_the_output():
    torch.manual_seed(0)
    pool = fl.SelfAttentionPool(5, glimpses=1, hidden=4, output_dim=3, dropout=0.0, token_dropout=0.5).train()
    x = torch.randn(8, 10, 5)
    first, second = pool(x), pool(x)
    assert not torch.equal(first, second)
    assert not torch.equal(first, pool.eval()(x))
