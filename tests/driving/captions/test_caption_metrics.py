"""The caption metrics: pycocoevalcap's BLEU-4 against a brute-force corpus BLEU, METEOR, CIDEr-D, Java."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from examples.driving.captions import metrics

from ...conftest import import_extra

REFERENCES = [
    "because the light is red",
    "since a pedestrian is crossing the street",
    "because the road ahead is clear",
    "to make a turn at the intersection",
]
HYPOTHESES = [
    "because the light is red",
    "because a pedestrian is crossing the road",
    "because the road is clear",
    "to make a turn",
]


@pytest.fixture(autouse=True)
def _captions_extra():
    import_extra("pycocoevalcap", "captions")


def brute_force_bleu4(references: list[str], hypotheses: list[str]) -> float:
    """Corpus BLEU-4 (Papineni et al.): clipped n-gram precisions over the corpus, brevity penalty."""
    matches, totals = [0] * 4, [0] * 4
    hypothesis_length = reference_length = 0
    for reference, hypothesis in zip(references, hypotheses):
        ref, hyp = reference.split(), hypothesis.split()
        hypothesis_length += len(hyp)
        reference_length += len(ref)
        for n in range(1, 5):
            hyp_grams = Counter(tuple(hyp[i : i + n]) for i in range(len(hyp) - n + 1))
            ref_grams = Counter(tuple(ref[i : i + n]) for i in range(len(ref) - n + 1))
            matches[n - 1] += sum(min(count, ref_grams[gram]) for gram, count in hyp_grams.items())
            totals[n - 1] += max(len(hyp) - n + 1, 0)
    precision = math.exp(sum(math.log(m / t) for m, t in zip(matches, totals)) / 4)
    brevity = (
        1.0 if hypothesis_length > reference_length else math.exp(1 - reference_length / hypothesis_length)
    )
    return 100 * precision * brevity


def test_bleu4_is_the_corpus_bleu():
    scores = metrics.caption_scores(REFERENCES, HYPOTHESES, meteor=False)
    assert scores["bleu4"] == pytest.approx(brute_force_bleu4(REFERENCES, HYPOTHESES), rel=1e-6)
    assert set(scores) == {"bleu4", "cider"}


def test_perfect_captions_score_highest(java):
    perfect = metrics.caption_scores(REFERENCES, REFERENCES)
    assert perfect["bleu4"] == pytest.approx(100.0)
    assert perfect["meteor"] > 99.0
    assert perfect["cider"] == pytest.approx(1000.0, rel=1e-6)  # CIDEr-D's 10 x cosine of identical vectors
    partial = metrics.caption_scores(REFERENCES, HYPOTHESES)
    for name in ("bleu4", "meteor", "cider"):
        assert 0 < partial[name] < perfect[name]


def test_empty_hypotheses_score_zero_not_crash():
    scores = metrics.caption_scores(REFERENCES, [""] * 4, meteor=False)
    assert scores["bleu4"] == pytest.approx(0.0, abs=1e-6)


def test_mismatched_inputs_and_missing_java_are_clear_errors(monkeypatch):
    with pytest.raises(ValueError, match="4 references for 3 hypotheses"):
        metrics.caption_scores(REFERENCES, HYPOTHESES[:3])
    with pytest.raises(ValueError, match="no sentences to score"):
        metrics.caption_scores([], [])
    monkeypatch.setattr(metrics.shutil, "which", lambda name: None)
    with pytest.raises(
        metrics.CaptionMetricsError, match="METEOR needs Java: the `java` command was not found"
    ):
        metrics.caption_scores(REFERENCES, HYPOTHESES)
    assert metrics.caption_scores(REFERENCES, HYPOTHESES, meteor=False)["bleu4"] > 0
