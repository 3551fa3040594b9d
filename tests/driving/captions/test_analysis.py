"""Generated justifications read back through the grammar, and the parts each model gets right."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from examples.driving.captions.analysis import (
    Reading,
    part_accuracies,
    probe_accuracies,
    read_justification,
    segment_vectors,
)
from examples.driving.captions.data import SLOTS, CaptionSegments
from examples.driving.captions.grammar import JUSTIFICATIONS
from examples.driving.world.labels import CAR_COLOR_NAMES, SIDES


def test_every_phrasing_reads_back_as_its_reason_paint_and_side():
    for reason, phrasings in JUSTIFICATIONS.items():
        for phrasing, color, side in itertools.product(phrasings, CAR_COLOR_NAMES, SIDES):
            named_color = color if "{color}" in phrasing else None
            named_side = side if "{side}" in phrasing else None
            sentence = phrasing.format(color=color, side=side)
            assert read_justification(sentence) == Reading(reason, named_color, named_side), sentence


def test_no_phrasing_belongs_to_two_reasons():
    owners: dict[str, set[str]] = {}
    for reason, phrasings in JUSTIFICATIONS.items():
        for phrasing in phrasings:
            owners.setdefault(phrasing.format(color="blue", side="left"), set()).add(reason)
    assert [text for text, reasons in owners.items() if len(reasons) > 1] == []


def test_what_is_not_a_phrasing_does_not_read_back():
    assert read_justification("because a blue car") is None
    assert read_justification("because a blue car is crossing from the top") is None
    assert read_justification("the light is red because") is None


def test_part_accuracies_count_each_part_against_the_reference():
    reasons = ["crossing_vehicle", "crossing_vehicle", "congestion", "red_light", "crossing_pedestrian"]
    colors = ["blue", "white", "black", None, None]
    sides = ["left", "right", None, None, "left"]
    hypotheses = [
        "because a blue car is crossing from the right",  # reason and paint right, side wrong
        "because a white vehicle comes from the right",  # all right
        "because the light is red",  # wrong reason, so no paint
        "because the light is red",  # right
        "because a <UNK> is",  # not a phrasing
    ]
    parts = part_accuracies(reasons, colors, sides, hypotheses)
    assert parts["grammatical"] == pytest.approx(100 * 4 / 5)
    assert parts["reason"] == pytest.approx(100 * 3 / 5)
    assert parts["color"] == pytest.approx(100 * 2 / 3)
    assert parts["side"] == pytest.approx(100 * 1 / 3)
    none_named = part_accuracies(["red_light"], [None], [None], ["because the light is red"])
    assert math.isnan(none_named["color"])
    assert math.isnan(none_named["side"])
    with pytest.raises(ValueError, match="2 reasons, 1 colours, 1 sides and 1 hypotheses"):
        part_accuracies(["red_light", "clear"], [None], [None], ["x"])


def _segments(colors, sides, frames_per_segment=4):
    """Segments of consecutive frames, each attending its own frames in all 20 slots (the first masked)."""
    count = len(colors)
    slots = np.repeat(np.arange(count)[:, None] * frames_per_segment, SLOTS, axis=1)
    slots = slots + np.tile(np.arange(SLOTS) * frames_per_segment // SLOTS, (count, 1))
    mask = np.ones((count, SLOTS), np.float32)
    mask[:, 0] = 0.0
    return CaptionSegments(
        drive=np.zeros(count, np.int64), start=slots[:, 0], stop=slots[:, -1] + 1, slots=slots, mask=mask,
        actions=("",) * count, justifications=("",) * count, reasons=("crossing_vehicle",) * count,
        colors=tuple(colors), sides=tuple(sides),
    )  # fmt: skip


def test_segment_vectors_are_the_masked_mean_and_the_change_across_the_slots():
    segments = _segments(["blue"], ["left"])
    per_frame = np.random.default_rng(0).normal(size=(4, 3))
    vector = segment_vectors(per_frame, segments)
    rows = per_frame[segments.slots[0]]
    kept = rows[1:]  # slot 0 is masked
    np.testing.assert_allclose(vector[0, :3], kept.mean(0))
    np.testing.assert_allclose(vector[0, 3:], rows[10:].mean(0) - rows[1:10].mean(0))


def test_a_probe_reads_a_part_the_features_hold_and_not_one_they_lack():
    rng = np.random.default_rng(0)

    def split(count):
        colors = rng.choice(CAR_COLOR_NAMES, count).tolist()
        sides = rng.choice(SIDES, count).tolist()
        segments = _segments(colors, sides)
        per_frame = rng.normal(size=(4 * count, 8))
        for index, color in enumerate(colors):  # the paint written into the first channels, the side nowhere
            per_frame[4 * index : 4 * index + 4, CAR_COLOR_NAMES.index(color)] += 4.0
        return per_frame, segments

    accuracies = probe_accuracies(*split(300), *split(200))
    assert accuracies["color"][0] > 95.0
    assert accuracies["side"][0] < 65.0  # the side is noise: near chance (50)
    assert 40.0 < accuracies["side"][1] < 60.0
    assert math.isnan(accuracies["reason"][0])  # one reason only: nothing to tell apart
