"""BilinearAttention: MLB on every pair, a float64 loop over valid pairs, padding, masks, scorers, export."""

from __future__ import annotations

import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import fusionlib as fl
from fusionlib.tokens import from_config

from .conftest import import_extra

X_DIM, Y_DIM, GLIMPSES, HIDDEN, K = 5, 4, 3, 2, 3


def make_attention(**options):
    torch.manual_seed(0)
    settings_ = {"glimpses": GLIMPSES, "hidden": HIDDEN, "k": K, **options}
    return fl.BilinearAttention(X_DIM, Y_DIM, **settings_).double()


def padded_pair(batch=4, n=6, m=5, seed=1):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, n, X_DIM, dtype=torch.float64, generator=generator)
    y = torch.randn(batch, m, Y_DIM, dtype=torch.float64, generator=generator)
    x_lengths = torch.tensor([n, 3, 1, 0][:batch])
    y_lengths = torch.tensor([m, 2, m, 4][:batch])
    return x, y, x_lengths, y_lengths


def mlb_copy(attention):
    """fusionlib's own MLB with the attention's weights: its logits are MLB on each (x_i, y_j)."""
    mlb = fl.MLB((X_DIM, Y_DIM), attention.glimpses, mm_dim=attention.k * attention.hidden).double()
    with torch.no_grad():
        for linear, source in zip(mlb.projections.linears, (attention.x_projection, attention.y_projection)):
            linear.weight.copy_(source.weight)
            linear.bias.copy_(source.bias)
        mlb.linear_out.weight.copy_(attention.glimpse_logits.weight)
        mlb.linear_out.bias.copy_(attention.glimpse_logits.bias)
    return mlb


def loop_reference(attention, x, y, x_lengths, y_lengths, softmax="joint"):
    """Per sample and glimpse, each logit as a sum over channels, the softmax over the valid pairs only."""
    out = torch.zeros(x.shape[0], attention.glimpses, x.shape[1], y.shape[1], dtype=torch.float64)
    weight, bias = attention.glimpse_logits.weight, attention.glimpse_logits.bias
    for b in range(x.shape[0]):
        xs = torch.relu(attention.x_projection(x[b, : x_lengths[b]]))
        ys = torch.relu(attention.y_projection(y[b, : y_lengths[b]]))
        for g in range(attention.glimpses):
            logits = torch.zeros(len(xs), len(ys), dtype=torch.float64)
            for i in range(len(xs)):
                for j in range(len(ys)):
                    logits[i, j] = (
                        sum(weight[g, c] * xs[i, c] * ys[j, c] for c in range(xs.shape[1])) + bias[g]
                    )
            if logits.numel() == 0:
                continue
            if softmax == "joint":
                weights = torch.exp(logits - logits.max())
                weights = weights / weights.sum()
            else:
                weights = torch.exp(logits - logits.max(-1, keepdim=True).values)
                weights = weights / weights.sum(-1, keepdim=True)
            out[b, g, : len(xs), : len(ys)] = weights
    return out


def test_logits_are_mlb_on_every_pair_in_float64():
    attention = make_attention()
    x, y, _, _ = padded_pair()
    mlb = mlb_copy(attention)
    expected = mlb(x.unsqueeze(-2), y.unsqueeze(-3)).movedim(-1, -3)  # (B, G, N, M), pair by pair
    torch.testing.assert_close(attention.logits(x, y), expected, rtol=1e-12, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 7), m=st.integers(1, 7), glimpses=st.integers(1, 4), hidden=st.integers(1, 3),
       k=st.integers(1, 3))  # fmt: skip
def test_logits_are_mlb_for_any_sizes(n, m, glimpses, hidden, k):
    attention = make_attention(glimpses=glimpses, hidden=hidden, k=k)
    x, y, _, _ = padded_pair(batch=2, n=n, m=m)
    expected = mlb_copy(attention)(x.unsqueeze(-2), y.unsqueeze(-3)).movedim(-1, -3)
    torch.testing.assert_close(attention.logits(x, y), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("softmax", ["joint", "row"])
def test_attention_matches_a_loop_over_samples_glimpses_and_valid_pairs(softmax):
    attention = make_attention(softmax=softmax)
    x, y, x_lengths, y_lengths = padded_pair()
    maps = attention(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    torch.testing.assert_close(maps, loop_reference(attention, x, y, x_lengths, y_lengths, softmax))


def test_joint_maps_sum_to_one_over_valid_pairs_and_row_maps_per_valid_row():
    x, y, x_lengths, y_lengths = padded_pair()
    joint = make_attention()(x, y, x_lengths=x_lengths, y_lengths=y_lengths).sum((-1, -2))
    has_pairs = ((x_lengths > 0) & (y_lengths > 0)).double()[:, None].expand(-1, GLIMPSES)
    torch.testing.assert_close(joint, has_pairs)
    rows = make_attention(softmax="row")(x, y, x_lengths=x_lengths, y_lengths=y_lengths).sum(-1)
    valid_rows = (torch.arange(x.shape[1]) < x_lengths[:, None]) & (y_lengths[:, None] > 0)
    torch.testing.assert_close(rows, valid_rows.double()[:, None].expand_as(rows))


def test_padding_values_nan_included_change_nothing_and_get_zero_gradient():
    attention = make_attention()
    x, y, x_lengths, y_lengths = padded_pair()
    x_mask = torch.arange(x.shape[1]) < x_lengths[:, None]
    y_mask = torch.arange(y.shape[1]) < y_lengths[:, None]
    clean = attention(x, y, x_mask, y_mask)
    x_poisoned = torch.where(x_mask[..., None], x, float("nan")).requires_grad_()
    y_poisoned = torch.where(y_mask[..., None], y, float("inf")).requires_grad_()
    poisoned = attention(x_poisoned, y_poisoned, x_mask, y_mask)
    torch.testing.assert_close(poisoned, clean, rtol=0, atol=0)
    (poisoned * torch.randn_like(poisoned)).sum().backward()
    assert torch.isfinite(x_poisoned.grad).all()
    assert torch.isfinite(y_poisoned.grad).all()
    assert (x_poisoned.grad[~x_mask] == 0).all()
    assert (y_poisoned.grad[~y_mask] == 0).all()


def test_an_empty_side_gives_exact_zeros_with_finite_gradients():
    attention = make_attention()
    x, y, _, _ = padded_pair()
    x.requires_grad_()
    maps = attention(x, y, x_lengths=torch.zeros(4, dtype=torch.long))
    assert (maps == 0).all()
    maps.sum().backward()
    assert torch.isfinite(x.grad).all()


def test_permuting_tokens_with_their_masks_permutes_the_maps():
    attention = make_attention()
    x, y, x_lengths, y_lengths = padded_pair()
    x_mask = torch.arange(x.shape[1]) < x_lengths[:, None]
    y_mask = torch.arange(y.shape[1]) < y_lengths[:, None]
    p, q = torch.randperm(x.shape[1]), torch.randperm(y.shape[1])
    maps = attention(x, y, x_mask, y_mask)
    permuted = attention(x[:, p], y[:, q], x_mask[:, p], y_mask[:, q])
    torch.testing.assert_close(permuted, maps[:, :, p][:, :, :, q])


def test_integer_masks_and_lengths_mean_the_same_as_bool_masks():
    attention = make_attention()
    x, y, x_lengths, y_lengths = padded_pair()
    x_mask = torch.arange(x.shape[1]) < x_lengths[:, None]
    y_mask = torch.arange(y.shape[1]) < y_lengths[:, None]
    expected = attention(x, y, x_mask, y_mask)
    torch.testing.assert_close(attention(x, y, x_mask.long(), y_mask.int()), expected, rtol=0, atol=0)
    torch.testing.assert_close(
        attention(x, y, x_lengths=x_lengths, y_lengths=y_lengths), expected, rtol=0, atol=0
    )


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"x_mask": torch.ones(4, 6)}, TypeError, "x_mask must be a bool tensor or an integer tensor"),
        ({"y_mask": torch.full((4, 5), 2)}, ValueError, r"y_mask must hold only 0 and 1, got values \[2\]"),
        ({"y_mask": torch.ones(4, 6, dtype=torch.bool)}, ValueError, r"y_mask must have shape \(\*, 5\)"),
        ({"x_lengths": torch.tensor([7, 1, 1, 1])}, ValueError, r"x_lengths must be in \[0, 6\]"),
        ({"x_lengths": torch.tensor([1.0])}, TypeError, "x_lengths must be an integer tensor"),
        ({"x_mask": torch.ones(4, 6, dtype=torch.bool), "x_lengths": torch.ones(4, dtype=torch.long)},
         ValueError, "give x_mask or x_lengths, not both"),
        ({"y_mask": torch.ones(3, 5, dtype=torch.bool)}, ValueError, "y_mask of shape .3, 5. does not broadcast"),
    ],
)  # fmt: skip
def test_malformed_masks_are_named(kwargs, error, message):
    x, y, _, _ = padded_pair()
    with pytest.raises(error, match=message):
        make_attention()(x, y, **kwargs)


def test_wrong_token_widths_are_named():
    x, _y, _, _ = padded_pair()
    with pytest.raises(
        ValueError, match=r"BilinearAttention: y must have shape \(\*, tokens, 4\), got shape"
    ):
        make_attention()(x, x)


def test_leading_dims_broadcast_and_unbatched_inputs_work():
    attention = make_attention()
    x, y, _, _ = padded_pair()
    shared_words = y[:1]  # one question for every image
    torch.testing.assert_close(attention(x, shared_words), attention(x, shared_words.expand(4, -1, -1)))
    torch.testing.assert_close(attention(x[0], y[0]), attention(x, y)[0])


@pytest.mark.parametrize("name", ["block", "mutan"])
def test_a_registered_fusion_scores_each_pair(name):
    options = {"block": {"mm_dim": 6, "chunks": 2, "rank": 2}, "mutan": {"mm_dim": 6, "rank": 2}}[name]
    attention = make_attention(scorer=name, scorer_options=options)
    x, y, x_lengths, y_lengths = padded_pair()
    maps = attention(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    for b in range(2):  # one sample at a time, one pair at a time
        n, m = int(x_lengths[b]), int(y_lengths[b])
        logits = torch.stack(
            [torch.stack([attention.scorer(x[b, i], y[b, j]) for j in range(m)]) for i in range(n)]
        )
        expected = torch.softmax(logits.permute(2, 0, 1).reshape(GLIMPSES, -1), -1).view(GLIMPSES, n, m)
        torch.testing.assert_close(maps[b, :, :n, :m], expected)
        assert (maps[b, :, n:] == 0).all()
        assert (maps[b, :, :, m:] == 0).all()


def test_the_ban_count_and_the_closed_form():
    attention = fl.BilinearAttention(2048, 1024, glimpses=8, hidden=1024, k=3)
    width = 3 * 1024
    assert (
        fl.count_parameters(attention)
        == (2048 + 1) * width + (1024 + 1) * width + (width + 1) * 8
        == 9_467_912
    )


def test_config_round_trips_with_a_name_and_with_a_built_scorer():
    for attention in (make_attention(softmax="row", dropout=0.25),
                      make_attention(scorer=fl.MLB((X_DIM, Y_DIM), GLIMPSES, mm_dim=4).double())):  # fmt: skip
        rebuilt = from_config(attention.config()).double()
        assert rebuilt.config() == attention.config()
        rebuilt.load_state_dict(attention.state_dict())
        x, y, _, _ = padded_pair()
        torch.testing.assert_close(rebuilt.eval()(x, y), attention.eval()(x, y), rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"the scorer must take input_dims=.5, 4. and give output_dim=3"):
        make_attention(scorer=fl.MLB((X_DIM, Y_DIM), 2, mm_dim=4))


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_masking_is_safe_in_low_precision(dtype):
    attention = make_attention().to(dtype)
    x, y, x_lengths, y_lengths = padded_pair()
    maps = attention(x.to(dtype), y.to(dtype), x_lengths=x_lengths, y_lengths=y_lengths)
    assert maps.dtype == dtype
    assert torch.isfinite(maps).all()
    expected = make_attention()(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    # Inputs and weights rounded to the dtype, a few products deep: a few units of its last place.
    tolerance = 8 * torch.finfo(dtype).eps
    torch.testing.assert_close(maps.double(), expected, rtol=tolerance, atol=tolerance)


def test_export_with_masks_and_a_dynamic_batch_matches_eager():
    attention = make_attention().float().eval()
    x, y, x_lengths, y_lengths = (t.float() if t.is_floating_point() else t for t in padded_pair())
    x_mask = torch.arange(x.shape[1]) < x_lengths[:, None]
    y_mask = torch.arange(y.shape[1]) < y_lengths[:, None]
    batch = torch.export.Dim("batch", min=1, max=64)
    program = torch.export.export(attention, (x, y, x_mask, y_mask),
                                  dynamic_shapes=({0: batch}, {0: batch}, {0: batch}, {0: batch}))  # fmt: skip
    for size in (1, 3):
        args = (x[:size], y[:size], x_mask[:size], y_mask[:size])
        torch.testing.assert_close(program.module()(*args), attention(*args))


@pytest.mark.onnx
def test_onnx_export_with_masks_matches_onnxruntime(tmp_path):
    onnxruntime = import_extra("onnxruntime", "onnx")
    import_extra("onnxscript", "onnx")
    attention = make_attention().float().eval()
    x, y, x_lengths, y_lengths = (t.float() if t.is_floating_point() else t for t in padded_pair())
    args = (
        x,
        y,
        torch.arange(x.shape[1]) < x_lengths[:, None],
        torch.arange(y.shape[1]) < y_lengths[:, None],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(attention, args, dynamo=True, verbose=False)
    path = tmp_path / "bilinear_attention.onnx"
    program.save(str(path))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {arg.name: value.numpy() for arg, value in zip(session.get_inputs(), args)}
    (out,) = session.run(None, feeds)
    torch.testing.assert_close(torch.from_numpy(out), attention(*args), rtol=1e-5, atol=1e-6)


def test_compiled_matches_eager():
    import torch._dynamo

    torch._dynamo.reset()
    attention = make_attention().float().eval()
    x, y, x_lengths, y_lengths = (t.float() if t.is_floating_point() else t for t in padded_pair())
    compiled = torch.compile(attention, backend="aot_eager", fullgraph=True)
    args = (
        x,
        y,
        torch.arange(x.shape[1]) < x_lengths[:, None],
        torch.arange(y.shape[1]) < y_lengths[:, None],
    )
    torch.testing.assert_close(compiled(*args), attention(*args))
    torch._dynamo.reset()
