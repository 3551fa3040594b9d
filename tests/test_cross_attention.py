"""CrossAttention: against a float64 loop over samples, heads and valid tokens; the properties of §3."""

from __future__ import annotations

import math

import pytest
import torch

import fusionlib as fl
from fusionlib.tokens import from_config

QUERY, CONTEXT, DIM, HEADS = 6, 5, 8, 2


def make_cross(**options):
    torch.manual_seed(0)
    settings = {"dim": DIM, "heads": HEADS, "layers": 2, "dropout": 0.0, **options}
    return fl.CrossAttention(QUERY, CONTEXT, **settings).double().eval()


def padded_streams(batch=4, t_q=5, t_k=7, seed=1):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, t_q, QUERY, dtype=torch.float64, generator=generator)
    c = torch.randn(batch, t_k, CONTEXT, dtype=torch.float64, generator=generator)
    return x, c, torch.tensor([t_q, 2, 5, 1][:batch]), torch.tensor([t_k, 3, 0, 1][:batch])


def layer_norm(layer, z):
    mean = z.mean(-1, keepdim=True)
    var = ((z - mean) ** 2).mean(-1, keepdim=True)
    return (z - mean) / torch.sqrt(var + layer.eps) * layer.weight + layer.bias


def loop_reference(module, x, c, x_lengths, c_lengths):
    """One sample at a time, only its real tokens, each head's softmax written out; MulT's embedding."""
    out = torch.zeros(x.shape[0], x.shape[1], module.dim, dtype=torch.float64)
    head = module.dim // module.heads
    for b in range(x.shape[0]):
        z, memory = x[b, : x_lengths[b]], c[b, : c_lengths[b]]
        if module.query_projection is not None:
            z = z @ module.query_projection.weight.T
        if module.context_projection is not None:
            memory = memory @ module.context_projection.weight.T
        if module.scale_embeddings:
            z, memory = z * math.sqrt(module.dim), memory * math.sqrt(module.dim)
        for layer in module.layers:
            norm_context = layer.norm_context or layer.norm_query
            zn, cn = layer_norm(layer.norm_query, z), layer_norm(norm_context, memory)
            attention = layer.attention
            q = zn @ attention.query.weight.T + attention.query.bias
            k = cn @ attention.key.weight.T + attention.key.bias
            v = cn @ attention.value.weight.T + attention.value.bias
            heads = torch.zeros(len(z), module.dim, dtype=torch.float64)
            for h in range(module.heads):
                part = slice(h * head, (h + 1) * head)
                for i in range(len(z)):
                    if not len(memory):
                        continue  # nothing to attend: the branch adds 0
                    scores = torch.stack(
                        [q[i, part] @ k[j, part] / math.sqrt(head) for j in range(len(memory))]
                    )
                    weights = torch.exp(scores - scores.max())
                    heads[i, part] = (weights / weights.sum()) @ v[:, part]
            attended = heads @ attention.output.weight.T + attention.output.bias
            if not len(memory):
                attended = torch.zeros_like(attended)
            z = z + attended
            hidden = torch.relu(layer_norm(layer.norm_feedforward, z) @ layer.feedforward.expand.weight.T
                                + layer.feedforward.expand.bias)  # fmt: skip
            z = z + hidden @ layer.feedforward.contract.weight.T + layer.feedforward.contract.bias
        if module.final_norm is not None:
            z = layer_norm(module.final_norm, z)
        out[b, : len(z)] = z
    return out


@pytest.mark.parametrize("options", [{}, {"shared_norm": True, "scale_embeddings": True}])
def test_matches_a_loop_over_samples_heads_and_valid_tokens(options):
    module = make_cross(**options)
    x, c, x_lengths, c_lengths = padded_streams()
    out = module(x, c, x_lengths=x_lengths, context_lengths=c_lengths)
    torch.testing.assert_close(out, loop_reference(module, x, c, x_lengths, c_lengths))


def test_the_explicit_maps_path_computes_what_sdpa_computes():
    module = make_cross()
    x, c, x_lengths, c_lengths = padded_streams()
    plain = module(x, c, x_lengths=x_lengths, context_lengths=c_lengths)
    with_maps, maps = module(x, c, x_lengths=x_lengths, context_lengths=c_lengths, return_attention=True)
    torch.testing.assert_close(with_maps, plain)
    assert len(maps) == 2
    assert maps[0].shape == (4, HEADS, 5, 7)
    sums = maps[0].sum(-1)
    expected = (c_lengths > 0).double()[:, None, None].expand_as(sums)
    torch.testing.assert_close(sums, expected)
    assert (maps[0][1, :, :, 3:] == 0).all()


def test_the_written_out_scores_compute_what_sdpa_computes_with_their_gradients():
    from fusionlib.tokens._attention import use_scores, written_out

    generator = torch.Generator().manual_seed(3)
    q, k, v = (torch.randn(16, 4, t, 6, dtype=torch.float64, generator=generator).requires_grad_()
               for t in (9, 14, 14))  # fmt: skip
    lengths = torch.tensor([14, 7, 0, 1] * 4)
    allowed = (torch.arange(14) < lengths[:, None])[:, None, None, :]  # sample 2 (and 6, ...) has no key
    has_key = allowed.any(-1, keepdim=True)
    assert use_scores(q, k)
    assert not use_scores(q[:1], k[:1])
    assert not use_scores(q, k.repeat(1, 1, 3, 1))
    ours = written_out(q, k, v, allowed, has_key, 0.0)
    sdpa = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=allowed | ~has_key) * has_key
    torch.testing.assert_close(ours, sdpa)
    grad = torch.randn(ours.shape, dtype=torch.float64, generator=generator)
    for a, b in zip(torch.autograd.grad(ours, (q, k, v), grad), torch.autograd.grad(sdpa, (q, k, v), grad)):
        torch.testing.assert_close(a, b)
    assert (ours[2] == 0).all()


def test_a_batch_on_the_written_out_path_equals_each_sample_through_sdpa():
    module = make_cross()
    x, c, x_lengths, c_lengths = padded_streams(batch=4)
    x, c = x.repeat(8, 1, 1), c.repeat(8, 1, 1)  # 32 samples x 2 heads: the written-out path
    x_lengths, c_lengths = x_lengths.repeat(8), c_lengths.repeat(8)
    batched = module(x, c, x_lengths=x_lengths, context_lengths=c_lengths)
    for b in range(4):  # one sample: 2 (sample, head) pairs, SDPA
        alone = module(
            x[b : b + 1], c[b : b + 1], x_lengths=x_lengths[b : b + 1], context_lengths=c_lengths[b : b + 1]
        )
        torch.testing.assert_close(batched[b : b + 1], alone)


def test_padding_values_nan_included_change_nothing_and_padded_queries_are_zero():
    module = make_cross(positions=True)
    x, c, x_lengths, c_lengths = padded_streams()
    x_mask = torch.arange(x.shape[1]) < x_lengths[:, None]
    c_mask = torch.arange(c.shape[1]) < c_lengths[:, None]
    clean = module(x, c, x_mask, c_mask)
    x_poisoned = torch.where(x_mask[..., None], x, float("nan")).requires_grad_()
    c_poisoned = torch.where(c_mask[..., None], c, float("inf")).requires_grad_()
    poisoned = module(x_poisoned, c_poisoned, x_mask, c_mask)
    torch.testing.assert_close(poisoned, clean, rtol=0, atol=0)
    assert (poisoned[~x_mask] == 0).all()
    poisoned.sum().backward()
    assert (c_poisoned.grad[~c_mask] == 0).all()
    assert torch.isfinite(c_poisoned.grad).all()
    assert torch.isfinite(x_poisoned.grad).all()


def test_permuting_the_context_with_its_mask_changes_nothing():
    module = make_cross()
    x, c, _, c_lengths = padded_streams()
    c_mask = torch.arange(c.shape[1]) < c_lengths[:, None]
    p = torch.randperm(c.shape[1])
    torch.testing.assert_close(
        module(x, c[:, p], context_mask=c_mask[:, p]), module(x, c, context_mask=c_mask)
    )


def test_one_context_token_gives_an_attention_branch_constant_over_queries():
    module = make_cross(layers=1)
    x, c, _, _ = padded_streams(t_k=1)
    layer = module.layers[0]
    z = module.query_projection(x)
    attended, _ = layer.attention(layer.norm_query(z), layer.norm_context(module.context_projection(c)), None)
    torch.testing.assert_close(attended, attended[:, :1].expand_as(attended))


def test_zero_layers_is_the_projection():
    module = make_cross(layers=0, final_norm=False)
    x, c, _, _ = padded_streams()
    torch.testing.assert_close(module(x, c), module.query_projection(x))


def test_the_mult_count_and_the_closed_form():
    module = fl.CrossAttention(30, 30, heads=5, layers=5, shared_norm=True)
    d = 30
    assert fl.count_parameters(module) == 5 * (12 * d * d + 13 * d) + 2 * d == 56_010


def test_causal_is_mults_cross_length_mask():
    module = make_cross(causal=True, layers=1)
    x, c, _, _ = padded_streams(t_q=3, t_k=5)
    _, maps = module(x, c, return_attention=True)
    offset = 5 - 3
    for i in range(3):
        assert (maps[0][:, :, i, i + offset + 1 :] == 0).all()
        assert (maps[0][:, :, i, : i + offset + 1] > 0).all()


def test_self_attention_when_no_context_is_given():
    module = fl.CrossAttention(DIM, DIM, heads=HEADS, layers=2, dropout=0.0).double().eval()
    generator = torch.Generator().manual_seed(4)
    x = torch.randn(2, 5, DIM, dtype=torch.float64, generator=generator)
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 0, 0, 0]], dtype=torch.bool)
    out = module(x, None, mask)
    for b in range(2):  # each sample alone, without its padding, attends over itself
        n = int(mask[b].sum())
        torch.testing.assert_close(out[b, :n], module(x[b, :n], None))
    with pytest.raises(ValueError, match="context_mask and context_lengths need a context"):
        module(x, None, context_mask=mask)


def test_config_round_trip_and_errors():
    module = make_cross(shared_norm=True, positions=True, causal=True, attention_dropout=0.1)
    rebuilt = from_config(module.config()).double().eval()
    rebuilt.load_state_dict(module.state_dict())
    x, c, _, _ = padded_streams()
    torch.testing.assert_close(rebuilt(x, c), module(x, c), rtol=0, atol=0)
    with pytest.raises(ValueError, match="CrossAttention: dim=8 must be a multiple of heads=3"):
        fl.CrossAttention(QUERY, CONTEXT, dim=8, heads=3)
    with pytest.raises(ValueError, match=r"CrossAttention: context must have shape \(\*, tokens, 5\)"):
        make_cross()(x, x)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_masking_is_safe_in_low_precision(dtype):
    module = make_cross().to(dtype)
    x, c, x_lengths, c_lengths = padded_streams()
    out = module(x.to(dtype), c.to(dtype), x_lengths=x_lengths, context_lengths=c_lengths)
    assert torch.isfinite(out).all()
    reference = make_cross()(x, c, x_lengths=x_lengths, context_lengths=c_lengths)
    # Two layers of LayerNorm-ed attention in the dtype: a few dozen units of its last place at most.
    tolerance = 64 * torch.finfo(dtype).eps
    torch.testing.assert_close(out.double(), reference, rtol=tolerance, atol=tolerance)


def test_export_and_compile_with_masks_match_eager():
    import torch._dynamo

    module = make_cross(positions=True).float()
    x, c, x_lengths, c_lengths = padded_streams()
    args = (x.float(), c.float(), torch.arange(5) < x_lengths[:, None], torch.arange(7) < c_lengths[:, None])
    batch = torch.export.Dim("batch", min=1, max=64)
    program = torch.export.export(module, args, dynamic_shapes=({0: batch},) * 4)
    for size in (1, 3):
        torch.testing.assert_close(
            program.module()(*(a[:size] for a in args)), module(*(a[:size] for a in args))
        )
    torch._dynamo.reset()
    compiled = torch.compile(module, backend="aot_eager", fullgraph=True)
    torch.testing.assert_close(compiled(*args), module(*args))
    torch._dynamo.reset()
