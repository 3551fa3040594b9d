"""BAN: against a float64 loop over samples, glimpses and valid tokens; permutations; padding; readouts."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl
from fusionlib.tokens import from_config
from fusionlib.tokens.ban import attended_pool

X_DIM, Y_DIM, GLIMPSES, HIDDEN = 5, 4, 3, 2


def make_ban(**options):
    torch.manual_seed(0)
    settings = {"glimpses": GLIMPSES, "hidden": HIDDEN, "k": 2, "k_pool": 3, **options}
    return fl.BAN(X_DIM, Y_DIM, **settings).double()


def padded_pair(batch=4, n=6, m=5, seed=1):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, n, X_DIM, dtype=torch.float64, generator=generator)
    y = torch.randn(batch, m, Y_DIM, dtype=torch.float64, generator=generator)
    return x, y, torch.tensor([n, 3, 1, 0][:batch]), torch.tensor([m, 2, m, 4][:batch])


def loop_reference(ban, x, y, x_lengths, y_lengths):
    """One sample at a time, only its valid tokens: the maps from the initial y, then per glimpse the
    pooled channels as a double sum over pairs, the groups of k_pool summed, the update added to each word."""
    outputs = []
    for b in range(x.shape[0]):
        n, m = int(x_lengths[b]), int(y_lengths[b])
        xs, ys = x[b, :n], y[b, :m].clone()
        if n and m:
            maps = ban.attention(xs, ys)  # (G, n, m): no padding left to mask
        for g, layers in enumerate(ban.glimpse_layers):
            x_hat = torch.relu(layers.x_projection(xs))
            y_hat = torch.relu(layers.y_projection(ys))
            channels = torch.zeros(ban.k_pool * ban.hidden, dtype=torch.float64)
            for i in range(n):
                for j in range(m):
                    channels += maps[g, i, j] * x_hat[i] * y_hat[j]
            pooled = torch.stack(
                [channels[h * ban.k_pool : (h + 1) * ban.k_pool].sum() for h in range(ban.hidden)]
            )
            ys = ys + layers.output(pooled)
        tokens = torch.zeros(y.shape[1], Y_DIM, dtype=torch.float64)
        tokens[:m] = ys
        outputs.append(tokens)
    return torch.stack(outputs)


def test_tokens_readout_matches_a_loop_over_samples_glimpses_and_valid_tokens():
    ban = make_ban()
    x, y, x_lengths, y_lengths = padded_pair()
    out = ban(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    torch.testing.assert_close(out, loop_reference(ban, x, y, x_lengths, y_lengths))


def test_sum_readout_is_the_masked_sum_of_the_tokens_readout():
    x, y, x_lengths, y_lengths = padded_pair()
    tokens = make_ban()(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    summed = make_ban(readout="sum")(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    torch.testing.assert_close(summed, loop_reference(make_ban(), x, y, x_lengths, y_lengths).sum(1))
    torch.testing.assert_close(summed, tokens.sum(1))


def test_permuting_x_tokens_with_their_mask_changes_nothing():
    ban = make_ban(readout="sum")
    x, y, x_lengths, y_lengths = padded_pair()
    x_mask = torch.arange(x.shape[1]) < x_lengths[:, None]
    p = torch.randperm(x.shape[1])
    torch.testing.assert_close(ban(x[:, p], y, x_mask[:, p], y_lengths=y_lengths),
                               ban(x, y, x_mask, y_lengths=y_lengths))  # fmt: skip


def test_padding_values_change_nothing_and_padded_words_stay_zero():
    ban = make_ban()
    x, y, x_lengths, y_lengths = padded_pair()
    x_mask = torch.arange(x.shape[1]) < x_lengths[:, None]
    y_mask = torch.arange(y.shape[1]) < y_lengths[:, None]
    clean = ban(x, y, x_mask, y_mask)
    x_poisoned = torch.where(x_mask[..., None], x, float("nan")).requires_grad_()
    y_poisoned = torch.where(y_mask[..., None], y, -float("inf")).requires_grad_()
    poisoned = ban(x_poisoned, y_poisoned, x_mask, y_mask)
    torch.testing.assert_close(poisoned, clean, rtol=0, atol=0)
    assert (poisoned[~y_mask] == 0).all()
    poisoned.sum().backward()
    assert (x_poisoned.grad[~x_mask] == 0).all()
    assert (y_poisoned.grad[~y_mask] == 0).all()
    assert torch.isfinite(x_poisoned.grad).all()
    assert torch.isfinite(y_poisoned.grad).all()


def test_an_image_without_regions_leaves_the_words_unchanged_but_for_the_biases():
    # No valid pair: every map is zero, so each glimpse pools zeros and adds only its output bias.
    ban = make_ban()
    x, y, _, y_lengths = padded_pair()
    out = ban(x, y, x_lengths=torch.zeros(4, dtype=torch.long), y_lengths=y_lengths)
    biases = sum(layers.output.bias for layers in ban.glimpse_layers)
    y_mask = torch.arange(y.shape[1]) < y_lengths[:, None]
    torch.testing.assert_close(out, torch.where(y_mask[..., None], y + biases, 0))


def test_uniform_attention_factorises_into_the_product_of_means():
    generator = torch.Generator().manual_seed(3)
    x = torch.randn(2, 6, 9, dtype=torch.float64, generator=generator)
    y = torch.randn(2, 4, 9, dtype=torch.float64, generator=generator)
    uniform = torch.full((2, 6, 4), 1 / 24, dtype=torch.float64)
    expected = (x.mean(-2) * y.mean(-2)).unflatten(-1, (3, 3)).sum(-1)
    torch.testing.assert_close(attended_pool(x, y, uniform, 3), expected)


def test_y_dim_may_differ_from_hidden_and_leading_dims_broadcast():
    ban = fl.BAN(X_DIM, 7, glimpses=2, hidden=3, k=1, k_pool=1).double()
    x = torch.randn(2, 3, 6, X_DIM, dtype=torch.float64)
    y = torch.randn(3, 5, 7, dtype=torch.float64)
    out = ban(x, y)
    assert out.shape == (2, 3, 5, 7)
    torch.testing.assert_close(out[1, 2], ban(x[1, 2], y[2]))


def test_return_attention_gives_the_maps_of_the_initial_words():
    ban = make_ban()
    x, y, x_lengths, y_lengths = padded_pair()
    _, maps = ban(x, y, x_lengths=x_lengths, y_lengths=y_lengths, return_attention=True)
    torch.testing.assert_close(maps, ban.attention(x, y, x_lengths=x_lengths, y_lengths=y_lengths))


def test_parameter_count_per_part():
    ban = fl.BAN(2048, 1024, glimpses=8, hidden=1024, k=3, k_pool=3)
    width = 3 * 1024
    attention = (2048 + 1) * width + (1024 + 1) * width + (width + 1) * 8
    glimpse = (2048 + 1) * width + (1024 + 1) * width + (1024 + 1) * 1024
    assert fl.count_parameters(ban) == attention + 8 * glimpse


def test_config_round_trip_and_errors():
    ban = make_ban(readout="sum", dropout=0.1, attention_dropout=0.5, softmax="row")
    rebuilt = from_config(ban.config()).double()
    rebuilt.load_state_dict(ban.state_dict())
    x, y, _, _ = padded_pair()
    torch.testing.assert_close(rebuilt.eval()(x, y), ban.eval()(x, y), rtol=0, atol=0)
    with pytest.raises(ValueError, match="BAN: readout must be one of 'tokens', 'sum', 'pooled', got 'mean'"):
        make_ban(readout="mean")
    with pytest.raises(ValueError, match="from_config: unknown token module 'Bann'"):
        from_config({"name": "Bann"})


def test_export_with_masks_and_compile_match_eager():
    import torch._dynamo

    ban = make_ban(readout="sum").float().eval()
    x, y, x_lengths, y_lengths = padded_pair()
    x, y = x.float(), y.float()
    args = (
        x,
        y,
        torch.arange(x.shape[1]) < x_lengths[:, None],
        torch.arange(y.shape[1]) < y_lengths[:, None],
    )
    batch = torch.export.Dim("batch", min=1, max=64)
    program = torch.export.export(ban, args, dynamic_shapes=({0: batch},) * 4)
    for size in (1, 3):
        torch.testing.assert_close(
            program.module()(*(a[:size] for a in args)), ban(*(a[:size] for a in args))
        )
    torch._dynamo.reset()
    compiled = torch.compile(ban, backend="aot_eager", fullgraph=True)
    torch.testing.assert_close(compiled(*args), ban(*args))
    torch._dynamo.reset()


@pytest.mark.parametrize(
    ("peer", "expected"),
    # Measured by building each peer's own modules on torch 2.13: openvqa's BAN (configs ban_8, ban_4) and
    # ban-vqa's BiAttention with its 8 BCNet and q_prj layers.
    [("openvqa", 93_411_363), ("openvqa-4", 51_427_347), ("ban-vqa", 60_034_595)],
)
def test_peer_configurations_have_the_peers_parameter_counts(peer, expected):
    ban = fl.BAN.like(peer)
    settings = fl.tokens.ban.PEERS[peer]
    x, y, g, h, k, kp = (settings[key] for key in ("x_dim", "y_dim", "glimpses", "hidden", "k", "k_pool"))
    # The closed form: each weight-normed layer has one scalar more than its nn.Linear.
    attention = (x + 1) * k * h + 1 + (y + 1) * k * h + 1 + (k * h + 1) * g + 1
    glimpse = (x + 1) * kp * h + 1 + (y + 1) * kp * h + 1 + (h + 1) * y + 1
    assert fl.count_parameters(ban) == attention + g * glimpse == expected


def test_weight_norm_keeps_the_values_it_reparametrises():
    torch.manual_seed(0)
    ban = make_ban(weight_norm=True)
    x, y, x_lengths, y_lengths = padded_pair()
    out = ban(x, y, x_lengths=x_lengths, y_lengths=y_lengths)
    torch.testing.assert_close(out, loop_reference(ban, x, y, x_lengths, y_lengths))
    layer = ban.glimpse_layers[0].output
    g, v = layer.parametrizations.weight.original0, layer.parametrizations.weight.original1
    torch.testing.assert_close(layer.weight, g * v / v.norm())
    with pytest.raises(ValueError, match=r"BAN\.like: unknown peer 'mcan'"):
        fl.BAN.like("mcan")


def test_drugbans_shared_layer_count():
    # 200,197: DrugBAN's weight_norm(BANLayer(128, 128, 256, h_out=2), name="h_mat") built from its code.
    ban = fl.BAN.like("drugban")
    width = 3 * 256
    projections = 2 * ((128 + 1) * width + 1)
    maps = 2 * width + 1 + 2  # DrugBAN's h_mat (weight-normed) and h_bias: our glimpse_logits
    assert fl.count_parameters(ban) == projections + maps + 2 * 256 == 200_197


@pytest.mark.parametrize("softmax", ["none", "joint"])
def test_shared_layer_matches_a_loop_over_samples_glimpses_and_pairs(softmax):
    torch.manual_seed(0)
    ban = fl.BAN(
        X_DIM, Y_DIM, glimpses=2, hidden=2, k=3, shared=True, batch_norm=True, softmax=softmax
    ).double()
    with torch.no_grad():
        ban.norm.running_mean.uniform_()
        ban.norm.running_var.uniform_(0.5, 2)
    ban.eval()
    x, y, x_lengths, y_lengths = padded_pair()
    out, maps = ban(x, y, x_lengths=x_lengths, y_lengths=y_lengths, return_attention=True)
    attention = ban.attention
    weight, bias = attention.glimpse_logits.weight, attention.glimpse_logits.bias
    for b in range(x.shape[0]):
        n, m = int(x_lengths[b]), int(y_lengths[b])
        xs = torch.relu(attention.x_projection(x[b, :n]))
        ys = torch.relu(attention.y_projection(y[b, :m]))
        channels = torch.zeros(6, dtype=torch.float64)
        for g in range(2):
            logits = torch.stack([torch.stack([(weight[g] * xs[i] * ys[j]).sum() + bias[g] for j in range(m)])
                                  for i in range(n)]) if n and m else torch.zeros(n, m, dtype=torch.float64)  # fmt: skip
            weights = (
                logits
                if softmax == "none" or not logits.numel()
                else torch.softmax(logits.flatten(), 0).view(n, m)
            )
            torch.testing.assert_close(maps[b, g, :n, :m], weights)
            for i in range(n):
                for j in range(m):
                    channels += weights[i, j] * xs[i] * ys[j]
        pooled = channels.view(2, 3).sum(-1)
        expected = (pooled - ban.norm.running_mean) / torch.sqrt(ban.norm.running_var + ban.norm.eps)
        torch.testing.assert_close(out[b], expected * ban.norm.weight + ban.norm.bias)


def test_shared_layer_options_are_checked():
    with pytest.raises(ValueError, match="readout='pooled' goes with shared=True"):
        fl.BAN(X_DIM, Y_DIM, readout="sum", shared=True)
    with pytest.raises(ValueError, match="batch_norm applies to the pooled vector of shared=True"):
        fl.BAN(X_DIM, Y_DIM, batch_norm=True)
