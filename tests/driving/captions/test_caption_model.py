"""The caption model: the per-slot fusion against the official flattening, the loss, the decoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fusionlib as fl
from examples.driving.captions.data import SLOTS, CaptionInputs
from examples.driving.captions.decoder import AttentionDecoder
from examples.driving.captions.model import CaptionConfig, CaptionNet, caption_loss
from examples.driving.captions.vocabulary import START, TOKENS


def _inputs(batch: int = 3, layer: int = 6, decision: int = 9, vocabulary: int = 12) -> CaptionInputs:
    generator = torch.Generator().manual_seed(0)
    mask = torch.ones(batch, SLOTS)
    mask[0, :5] = 0
    return CaptionInputs(
        layer=torch.randn(batch, SLOTS, layer, generator=generator) * mask[..., None],
        decision=torch.randn(batch, SLOTS, decision, generator=generator) * mask[..., None],
        mask=mask,
        tokens=torch.randint(0, vocabulary, (batch, TOKENS), generator=generator),
    )


@pytest.mark.parametrize("fusion", ["block", "mlb", "cat_mlp", "mutan"])
def test_beef_fuses_each_slot_as_the_official_flattening_does(fusion):
    inputs = _inputs()
    model = CaptionNet(CaptionConfig(fusion=fusion, fused_dim=16), 6, 9, 12).eval()
    assert model.fusion is not None
    # The official code fuses the b*s rows as a 2-D batch and reshapes back, then applies the mask.
    flat = model.fusion(inputs.layer.reshape(-1, 6), inputs.decision.reshape(-1, 9)).reshape(3, SLOTS, 16)
    expected = flat * inputs.mask[..., None]
    torch.testing.assert_close(model.encode(inputs), expected)
    assert (model.encode(inputs)[0, :5] == 0).all()


def test_baselines_read_one_feature_alone():
    inputs = _inputs()
    layer = CaptionNet(CaptionConfig(method="layer2"), 6, 9, 12)
    decision = CaptionNet(CaptionConfig(method="decision"), 6, 9, 12)
    assert layer.fusion is None
    torch.testing.assert_close(layer.encode(inputs), inputs.layer)
    torch.testing.assert_close(decision.encode(inputs), inputs.decision)
    assert CaptionConfig(method="decision").label == "decision"
    assert CaptionConfig().label == "beef[block]"
    with pytest.raises(ValueError, match="unknown caption method 'words'"):
        CaptionConfig(method="words")
    with pytest.raises(ValueError, match="unknown fusion 'blok'"):
        CaptionConfig(fusion="blok")


def test_loss_is_the_mean_nll_over_every_position_padding_included():
    torch.manual_seed(0)
    logp = torch.log_softmax(torch.randn(2, TOKENS - 1, 7), dim=-1)
    tokens = torch.randint(0, 7, (2, TOKENS))
    by_hand = -np.mean([float(logp[b, t, tokens[b, t + 1]]) for b in range(2) for t in range(TOKENS - 1)])
    assert float(caption_loss(logp, tokens)) == pytest.approx(by_hand, rel=1e-6)


def test_decoder_gives_distributions_and_attention():
    decoder = AttentionDecoder(11, 8, slots=SLOTS)
    features = torch.randn(4, SLOTS, 8)
    logp = decoder(features, torch.randint(0, 11, (4, TOKENS)))
    assert logp.shape == (4, TOKENS - 1, 11)
    torch.testing.assert_close(logp.exp().sum(-1), torch.ones(4, TOKENS - 1))
    ids, attention = decoder.generate(features, steps=5)
    assert ids.shape == (4, 5)
    torch.testing.assert_close(attention.sum(-1), torch.ones(4, 5))
    # Greedy decoding is the argmax of the teacher-forced step fed with its own previous word.
    first, _, _ = decoder.step(torch.full((4,), START), decoder.initial_state(features), features)
    assert torch.equal(ids[:, 0], first.argmax(-1))
    sampled = decoder.generate(
        features, steps=5, temperature=0.3, generator=torch.Generator().manual_seed(1)
    )[0]
    again = decoder.generate(features, steps=5, temperature=0.3, generator=torch.Generator().manual_seed(1))[
        0
    ]
    assert torch.equal(sampled, again)


def test_the_decoder_learns_to_say_what_the_slots_show():
    # Two kinds of segment, told apart only by their features: after training, greedy decoding writes
    # each one's sentence.
    torch.manual_seed(0)
    sentences = torch.tensor(
        [[START, 4, 5, 2] + [0] * (TOKENS - 4), [START, 6, 7, 8, 2] + [0] * (TOKENS - 5)]
    )
    features = torch.zeros(2, SLOTS, 4)
    features[0, :, 0] = 1
    features[1, :, 1] = 1
    decoder = AttentionDecoder(9, 4, slots=SLOTS)
    optimizer = torch.optim.Adam(decoder.parameters(), lr=0.02)
    for _ in range(150):
        loss = caption_loss(decoder(features, sentences), sentences)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    ids, _ = decoder.generate(features, steps=5)
    assert ids[0, :3].tolist() == [4, 5, 2]
    assert ids[1, :4].tolist() == [6, 7, 8, 2]


def test_beef_with_any_registered_fusion_trains():
    inputs = _inputs()
    for name in ("block", "mfb", "linear_sum"):
        model = CaptionNet(CaptionConfig(fusion=name, fused_dim=8), 6, 9, 12)
        loss = caption_loss(model(inputs), inputs.tokens)
        loss.backward()
        assert all(p.grad is not None for p in model.fusion.parameters())  # type: ignore[union-attr]
    assert isinstance(CaptionNet(CaptionConfig(), 6, 9, 12).fusion, fl.BLOCK)
