"""Generated justifications read back through the grammar, and the parts each model gets right."""

from __future__ import annotations

import itertools
import math

import pytest

from examples.driving.captions.analysis import Reading, part_accuracies, read_justification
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
