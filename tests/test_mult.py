"""MulT: its count, its composition of crossmodal and self-attention encoders, masked readouts, padding."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl
from fusionlib.tokens import from_config
from fusionlib.tokens.mult import read_out

DIMS = (7, 5, 3)


def make_mult(**options):
    torch.manual_seed(0)
    settings = {"dim": 4, "heads": 2, "layers": 1, "dropout": 0.0, "embed_dropout": 0.0, "attention_dropout": 0.0,
                "memory_attention_dropout": 0.0, **options}  # fmt: skip
    return fl.MulT(DIMS, 2, **settings).double().eval()


def streams(batch=3, lengths=(6, 4, 5), seed=1):
    generator = torch.Generator().manual_seed(seed)
    return [torch.randn(batch, t, d, dtype=torch.float64, generator=generator) for t, d in zip(lengths, DIMS)]


def test_the_count_at_mults_own_configuration_and_the_closed_form():
    mult = fl.MulT((300, 74, 35), output_dim=1)
    d, n, layers, memory_layers = 30, 3, 5, 5
    w = (n - 1) * d

    def encoder(width, depth):
        return depth * (12 * width * width + 13 * width) + 2 * width

    combined = n * w
    expected = ((300 + 74 + 35) * d + n * (n - 1) * encoder(d, layers) + n * encoder(w, memory_layers)
                + 2 * (combined * combined + combined) + combined + 1)  # fmt: skip
    # 1,073,731: the count of MulT's own MULTModel at these settings (its code run on torch 2.13).
    assert fl.count_parameters(mult) == expected == 1_073_731


def test_the_output_is_the_composition_of_its_encoders_one_sample_at_a_time():
    mult = make_mult()
    inputs = streams()
    lengths = [torch.tensor([6, 3, 1]), None, torch.tensor([5, 5, 2])]
    out = mult(*inputs, lengths=lengths)
    for b in range(3):  # each sample alone, cut to its real steps, with no mask at all
        cut = [x[b, : (int(n[b]) if n is not None else x.shape[1])] for x, n in zip(inputs, lengths)]
        projected = [p(x) for p, x in zip(mult.projections, cut)]
        readouts = []
        for t in range(3):
            others = [s for s in range(3) if s != t]
            joined = torch.cat(
                [enc(projected[t], projected[s]) for enc, s in zip(mult.crossmodal[t], others)], -1
            )
            readouts.append(mult.memories[t](joined, None)[-1])  # the last step, which is real here
        h = torch.cat(readouts)
        expected = mult.output(mult.hidden_out(torch.relu(mult.hidden_in(h))) + h)
        torch.testing.assert_close(out[b], expected)


def test_padding_values_change_nothing():
    mult = make_mult(readout="mean")
    inputs = streams()
    masks = [torch.arange(x.shape[1]) < torch.tensor([6, 2, 1])[:, None] for x in inputs]
    clean = mult(*inputs, masks=masks)
    poisoned = [torch.where(m[..., None], x, float("nan")) for x, m in zip(inputs, masks)]
    torch.testing.assert_close(mult(*poisoned, masks=masks), clean, rtol=0, atol=0)


def test_readouts_take_the_last_real_step_or_the_masked_mean():
    generator = torch.Generator().manual_seed(2)
    tokens = torch.randn(3, 5, 4, dtype=torch.float64, generator=generator)
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0]], dtype=torch.bool)
    last = read_out(tokens, mask, "last")
    torch.testing.assert_close(last[0], tokens[0, 2])
    torch.testing.assert_close(last[1], tokens[1, 4])
    assert (last[2] == 0).all()
    mean = read_out(tokens, mask, "mean")
    torch.testing.assert_close(mean[0], tokens[0, :3].mean(0))
    assert (mean[2] == 0).all()


def test_an_absent_stream_leaves_every_output_finite():
    mult = make_mult()
    inputs = streams()
    out = mult(*inputs, lengths=[None, torch.tensor([0, 0, 0]), None])
    assert torch.isfinite(out).all()


def test_return_attention_names_every_encoder():
    mult = make_mult()
    _, maps = mult(*streams(), return_attention=True)
    assert sorted(maps) == ["0", "0<-1", "0<-2", "1", "1<-0", "1<-2", "2", "2<-0", "2<-1"]
    assert maps["2<-0"][0].shape == (3, 2, 5, 6)
    assert len(maps["1"]) == 3  # memory_layers = max(layers, 3)


def test_config_round_trip_and_errors():
    mult = make_mult(attention_dropout=(0.1, 0.0, 0.0), input_dropout=(0.25, 0.0, 0.0), causal=True)
    rebuilt = from_config(mult.config()).double().eval()
    rebuilt.load_state_dict(mult.state_dict())
    torch.testing.assert_close(rebuilt(*streams()), mult(*streams()), rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"MulT: expected 3 streams \(input_dims=\[7, 5, 3\]\), got 2"):
        mult(*streams()[:2])
    with pytest.raises(ValueError, match=r"attention_dropout must be one float or one per stream \(3\)"):
        make_mult(attention_dropout=(0.1, 0.0))
