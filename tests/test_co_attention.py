"""CoAttention and SelfAttentionPool (MCAN): explicit float64 references, masking, counts, modes."""

from __future__ import annotations

import math

import pytest
import torch

import fusionlib as fl
from fusionlib.tokens import from_config
from fusionlib.tokens._norms import UnbiasedLayerNorm
from fusionlib.tokens.co_attention import GuidedAttentionBlock, SelfAttentionBlock

X_DIM, Y_DIM, DIM, HEADS = 6, 9, 8, 2


def make_mcan(**options):
    torch.manual_seed(0)
    settings = {"dim": DIM, "heads": HEADS, "layers": 2, "dropout": 0.0, **options}
    return fl.CoAttention(X_DIM, Y_DIM, **settings).double().eval()


def token_sets(batch=3, n=5, m=7, seed=1):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, n, X_DIM, dtype=torch.float64, generator=generator)
    y = torch.randn(batch, m, Y_DIM, dtype=torch.float64, generator=generator)
    return x, y, torch.tensor([n, 2, 1][:batch]), torch.tensor([m, 4, 0][:batch])


def explicit_attention(attention, z, context):
    """softmax(Q Kᵀ / √(d/h)) V per head, written out, then the output layer."""
    q, k, v = attention.query(z), attention.key(context), attention.value(context)
    head = q.shape[-1] // attention.heads
    parts = []
    for h in range(attention.heads):
        cut = slice(h * head, (h + 1) * head)
        weights = torch.softmax(q[:, cut] @ k[:, cut].T / math.sqrt(head), -1)
        parts.append(weights @ v[:, cut])
    return attention.output(torch.cat(parts, -1))


def explicit_block(block, x):
    x = block.after_attention.norm(x + explicit_attention(block.attention, x, x))
    return block.after_feedforward.norm(x + block.feedforward(x))


def explicit_guided(block, y, x):
    if not len(y):
        return y
    y = block.after_self_attention.norm(y + explicit_attention(block.self_attention, y, y))
    if len(x):
        y = block.after_guided_attention.norm(y + explicit_attention(block.guided_attention, y, x))
    else:  # no guide: that attention adds 0
        y = block.after_guided_attention.norm(y)
    return block.after_feedforward.norm(y + block.feedforward(y))


@pytest.mark.parametrize("mode", ["encoder_decoder", "stacked"])
@pytest.mark.parametrize("layernorm", ["torch", "mcan"])
def test_matches_explicit_blocks_one_sample_at_a_time_on_its_real_tokens(mode, layernorm):
    mcan = make_mcan(mode=mode, layernorm=layernorm)
    x, y, x_lengths, y_lengths = token_sets()
    out_x, out_y = mcan(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    for b in range(3):
        xs = mcan.x_projection(x[b, : x_lengths[b]])
        ys = mcan.y_projection(y[b, : y_lengths[b]])
        if mode == "encoder_decoder":
            for block in mcan.encoder:
                xs = explicit_block(block, xs)
            for block in mcan.decoder:
                ys = explicit_guided(block, ys, xs)
        else:
            for block, guided in zip(mcan.encoder, mcan.decoder):
                xs = explicit_block(block, xs)
                ys = explicit_guided(guided, ys, xs)
        torch.testing.assert_close(out_x[b, : x_lengths[b]], xs)
        torch.testing.assert_close(out_y[b, : y_lengths[b]], ys)
        assert (out_x[b, x_lengths[b] :] == 0).all()
        assert (out_y[b, y_lengths[b] :] == 0).all()


def test_the_two_modes_differ_and_padding_changes_nothing():
    x, y, x_lengths, y_lengths = token_sets()
    x_mask = torch.arange(5) < x_lengths[:, None]
    y_mask = torch.arange(7) < y_lengths[:, None]
    decoder_y = make_mcan()(x, y, x_mask, y_mask)[1]
    stacked_y = make_mcan(mode="stacked")(x, y, x_mask, y_mask)[1]
    assert (decoder_y - stacked_y).abs().max() > 1e-3
    mcan = make_mcan()
    poisoned = mcan(torch.where(x_mask[..., None], x, float("nan")), torch.where(y_mask[..., None], y, float("inf")),
                    x_mask, y_mask)  # fmt: skip
    clean = mcan(x, y, x_mask, y_mask)
    torch.testing.assert_close(poisoned[0], clean[0], rtol=0, atol=0)
    torch.testing.assert_close(poisoned[1], clean[1], rtol=0, atol=0)


def test_mcans_layer_norm_is_the_unbiased_formula():
    norm = UnbiasedLayerNorm(5).double()
    with torch.no_grad():
        norm.weight.uniform_()
        norm.bias.uniform_()
    z = torch.randn(3, 5, dtype=torch.float64)
    mean = z.sum(-1, keepdim=True) / 5
    std = torch.sqrt(((z - mean) ** 2).sum(-1, keepdim=True) / 4)
    torch.testing.assert_close(norm(z), norm.weight * (z - mean) / (std + 1e-6) + norm.bias)


def test_block_counts():
    d = 512
    assert (
        fl.count_parameters(SelfAttentionBlock(d, 8, 4, 0.1, "torch", None, None))
        == 12 * d * d + 13 * d
        == 3_152_384
    )
    assert (
        fl.count_parameters(GuidedAttentionBlock(d, 8, 4, 0.1, "mcan", None, None))
        == 16 * d * d + 19 * d
        == 4_204_032
    )
    # No projection where the widths already match.
    assert fl.count_parameters(fl.CoAttention(512, 512, layers=6)) == 6 * (3_152_384 + 4_204_032)


def test_maps_are_returned_per_layer_and_kind():
    mcan = make_mcan()
    x, y, x_lengths, y_lengths = token_sets()
    out = mcan(x, y, x_lengths=x_lengths, y_lengths=y_lengths, return_attention=True)
    maps = out[2]
    assert [len(maps[k]) for k in ("x_self", "y_self", "y_guided")] == [2, 2, 2]
    assert maps["y_guided"][0].shape == (3, HEADS, 7, 5)
    assert (maps["y_guided"][0][1, :, :, 2:] == 0).all()
    torch.testing.assert_close(out[1], mcan(x, y, x_lengths=x_lengths, y_lengths=y_lengths)[1])


def test_zero_layers_is_the_projection_and_config_round_trips():
    mcan = make_mcan(layers=0)
    x, y, _, _ = token_sets()
    torch.testing.assert_close(mcan(x, y)[1], mcan.y_projection(y))
    mcan = make_mcan(mode="stacked", layernorm="mcan")
    rebuilt = from_config(mcan.config()).double().eval()
    rebuilt.load_state_dict(mcan.state_dict())
    torch.testing.assert_close(rebuilt(x, y)[1], mcan(x, y)[1], rtol=0, atol=0)
    with pytest.raises(
        ValueError, match="CoAttention: mode must be one of 'encoder_decoder', 'stacked', got 'both'"
    ):
        make_mcan(mode="both")


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_low_precision_masking_is_finite(dtype):
    mcan = make_mcan().to(dtype)
    x, y, x_lengths, y_lengths = token_sets()
    out_x, out_y = mcan(x.to(dtype), y.to(dtype), x_lengths=x_lengths, y_lengths=y_lengths)
    assert torch.isfinite(out_x).all()
    assert torch.isfinite(out_y).all()


def test_self_attention_pool_matches_a_loop_and_handles_empty_rows():
    torch.manual_seed(0)
    pool = fl.SelfAttentionPool(X_DIM, glimpses=2, hidden=4, output_dim=3, dropout=0.0).double()
    x, _, x_lengths, _ = token_sets()
    x_lengths = torch.tensor([5, 2, 0])
    out = pool(x, lengths=x_lengths)
    for b in range(3):
        tokens = x[b, : x_lengths[b]]
        pooled = []
        for g in range(2):
            if not len(tokens):
                pooled.append(torch.zeros(X_DIM, dtype=torch.float64))
                continue
            scores = torch.stack([pool.score_out(torch.relu(pool.score_hidden(t)))[g] for t in tokens])
            weights = torch.exp(scores - scores.max())
            pooled.append((weights / weights.sum()) @ tokens)
        torch.testing.assert_close(out[b], pool.output(torch.cat(pooled)))
    maps = pool.attention(x, lengths=x_lengths)
    assert maps.shape == (3, 2, 5)
    assert (maps[2] == 0).all()
    assert (
        fl.count_parameters(fl.SelfAttentionPool(512, 1, 512, 1024))
        == 513 * 512 + 513 * 1 + 513 * 1024
        == 788_481
    )


def test_export_and_compile_with_masks_match_eager():
    import torch._dynamo

    mcan = make_mcan().float()
    x, y, x_lengths, y_lengths = token_sets()
    args = (x.float(), y.float(), torch.arange(5) < x_lengths[:, None], torch.arange(7) < y_lengths[:, None])
    batch = torch.export.Dim("batch", min=1, max=64)
    program = torch.export.export(mcan, args, dynamic_shapes=({0: batch},) * 4)
    for size in (1, 3):
        exported = program.module()(*(a[:size] for a in args))
        torch.testing.assert_close(exported[1], mcan(*(a[:size] for a in args))[1])
    torch._dynamo.reset()
    compiled = torch.compile(mcan, backend="aot_eager", fullgraph=True)
    torch.testing.assert_close(compiled(*args)[1], mcan(*args)[1])
    torch._dynamo.reset()
