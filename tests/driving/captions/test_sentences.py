"""The grammar, the vocabulary and the segments: sentences written from what happens, and their ids."""

from __future__ import annotations

import numpy as np
import pytest

from examples.driving.captions.grammar import (
    ACTIONS,
    JUSTIFICATIONS,
    MAX_WORDS,
    SUBJECTS,
    action_sentence,
    details_of,
    justification_sentence,
)
from examples.driving.captions.segments import AFTER_REASONS, CAUSE_REASONS, action_kind, cut_drive
from examples.driving.captions.vocabulary import END, NULL, START, TOKENS, UNK, Vocabulary, tokenize
from examples.driving.world.labels import (
    BACKGROUND,
    CAR_COLOR_NAMES,
    LEFT_BLINKER,
    NO_BLINKER,
    PARKED_VEHICLE,
    RED_LIGHT,
    SIDES,
)
from examples.driving.world.simulate import WorldConfig, simulate_drive


def test_every_event_has_several_wordings_within_the_word_limit():
    for table in (ACTIONS, JUSTIFICATIONS):
        for kind, phrasings in table.items():
            assert len(set(phrasings)) >= 3, kind
    longest_action = max(len(p.split()) for phrasings in ACTIONS.values() for p in phrasings)
    longest_reason = max(
        len(p.format(color="yellow", side="right").split())
        for phrasings in JUSTIFICATIONS.values()
        for p in phrasings
    )
    assert max(len(s.split()) for s in SUBJECTS) + longest_action + longest_reason <= MAX_WORDS
    assert set(CAUSE_REASONS.values()) | set(AFTER_REASONS.values()) <= set(JUSTIFICATIONS)


def test_sentences_are_drawn_from_the_generator():
    first = [action_sentence("stop", np.random.default_rng(5)) for _ in range(2)]
    assert first[0] == first[1]
    drawn = {justification_sentence("red_light", np.random.default_rng(seed)) for seed in range(40)}
    assert len(drawn) >= 4
    assert drawn <= set(JUSTIFICATIONS["red_light"])
    assert "because the light is red" in JUSTIFICATIONS["red_light"]


def test_tokenize_lowers_and_splits_off_punctuation():
    assert tokenize("The car (slowly) STOPS, & waits.") == ["the", "car", "slowly", "stops", "and", "waits"]


def test_vocabulary_orders_words_by_frequency_then_alphabetically():
    vocabulary = Vocabulary.build(["b a", "a c", "c a"])
    assert vocabulary.words == ("<NULL>", "<START>", "<END>", "<UNK>", "a", "c", "b")
    ids = vocabulary.encode("a b zebra")
    assert ids.shape == (TOKENS,)
    assert ids[:6].tolist() == [START, 4, 6, UNK, END, NULL]
    assert (ids[5:] == NULL).all()
    assert vocabulary.decode(ids) == "a b <UNK>"
    # Only the trailing <END>/<NULL> are dropped; a word after an early <END> stays, as in the official code.
    assert vocabulary.decode([START, 4, END, 5, END, NULL]) == "a <END> c"
    with pytest.raises(ValueError, match="at most 20 words, got 21"):
        vocabulary.encode(" ".join(["a"] * 21))


@pytest.mark.parametrize(
    ("speeds", "turn_degrees", "cause", "expected"),
    [
        ([10, 8, 4, 1, 0.2, 0.1], 0, RED_LIGHT, "stop"),
        ([0.1, 0.2, 0.1], 0, RED_LIGHT, "stopped"),
        ([0.1, 1, 3, 5], 0, BACKGROUND, "start"),
        ([10, 8, 6, 5], 0, BACKGROUND, "slow"),
        ([5, 6, 8, 9], 0, BACKGROUND, "accelerate"),
        ([9, 9.5, 9, 9.2], 0, BACKGROUND, "cruise"),
        ([5, 5, 5], 88, BACKGROUND, "turn_left"),
        ([5, 5, 5], -88, BACKGROUND, "turn_right"),
        ([10, 9, 9, 10], 10, PARKED_VEHICLE, "swerve"),
    ],
)
def test_action_kind_from_the_motion(speeds, turn_degrees, cause, expected):
    headings = np.radians(np.linspace(0, turn_degrees, len(speeds)))
    assert action_kind(np.array(speeds, float), headings, cause) == expected


def test_a_red_light_stop_then_the_green_light():
    fps = 3.0
    causes = np.array([BACKGROUND] * 30 + [RED_LIGHT] * 24 + [BACKGROUND] * 30)
    speeds = np.concatenate(
        [np.full(30, 10.0), np.linspace(10, 0, 12), np.zeros(10), [0.3, 1.0], np.linspace(1, 10, 30)]
    )
    headings = np.zeros(len(causes))
    blinkers = np.full(len(causes), NO_BLINKER)
    segments = cut_drive(causes, blinkers, speeds, headings, fps, np.random.default_rng(0))
    light = [s for s in segments if s.reason == "red_light"]
    assert [(s.start, s.stop, s.action) for s in light] == [(30, 54, "stop")]
    after = [s for s in segments if s.start == 54]
    assert [s.reason for s in after] == ["green_light"]
    assert after[0].action in ("start", "accelerate")
    for segment in segments:
        assert segment.stop - segment.start >= 2 * fps
        if causes[segment.start] == BACKGROUND and segment.reason != "green_light":
            assert segment.stop - segment.start <= 8 * fps + 4 * fps  # a piece, maybe with a short remainder
            assert segment.reason == "clear"
    starts = [s.start for s in segments]
    assert starts == sorted(starts)
    assert segments[0].start == 0


def test_a_turn_announced_by_the_blinker():
    fps = 3.0
    n = 60
    headings = np.concatenate([np.zeros(24), np.linspace(0, np.pi / 2, 6), np.full(30, np.pi / 2)])
    speeds = np.concatenate([np.linspace(10, 5, 24), np.full(6, 5.0), np.linspace(5, 10, 30)])
    blinkers = np.where(np.arange(n) < 30, LEFT_BLINKER, NO_BLINKER)
    segments = cut_drive(np.full(n, BACKGROUND), blinkers, speeds, headings, fps, np.random.default_rng(1))
    turns = [s for s in segments if s.action == "turn_left"]
    assert len(turns) == 1
    assert turns[0].reason == "route"
    before = [s for s in segments if s.stop <= turns[0].start]
    assert before
    assert all(s.reason == "turn" for s in before)


def test_segments_of_a_rendered_drive_agree_with_its_labels():
    drive = simulate_drive(WorldConfig(drive_seconds=90.0), np.random.SeedSequence(11))
    segments = cut_drive(
        drive.causes, drive.blinkers, drive.speeds, drive.headings, 3.0, np.random.default_rng(3),
        drive.subject_colors, drive.subject_sides,
    )  # fmt: skip
    assert len(segments) >= 8
    for segment in segments:
        labels = set(drive.causes[segment.start : segment.stop].tolist())
        assert len(labels) == 1  # a segment never straddles two annotations
        (label,) = labels
        if label != BACKGROUND:
            assert segment.reason == CAUSE_REASONS[label]
        # The paint and side it names are the ones recorded on its frames, and its words say them.
        recorded_color = set(drive.subject_colors[segment.start : segment.stop].tolist())
        recorded_side = set(drive.subject_sides[segment.start : segment.stop].tolist())
        if segment.color is not None:
            assert recorded_color == {CAR_COLOR_NAMES.index(segment.color)}
            assert f" {segment.color} " in segment.justification
        if segment.side is not None:
            assert recorded_side == {SIDES.index(segment.side)}
            assert segment.justification.endswith(f"from the {segment.side}")
        if label == BACKGROUND:
            assert segment.color is None
            assert segment.side is None
        assert len(f"{segment.action_text} {segment.justification}".split()) <= MAX_WORDS
        if segment.action.startswith("turn"):
            assert (drive.blinkers[max(segment.start - 9, 0) : segment.stop] != NO_BLINKER).any()


def test_a_justification_names_its_subject_and_needs_it():
    sentence = justification_sentence("crossing_vehicle", np.random.default_rng(0), color="blue", side="left")
    assert " blue " in sentence
    assert sentence.endswith("from the left")
    assert details_of("crossing_vehicle") == ("color", "side")
    assert details_of("crossing_pedestrian") == ("side",)
    assert details_of("red_light") == ()
    with pytest.raises(ValueError, match="'congestion' names the subject's color, and none was given"):
        justification_sentence("congestion", np.random.default_rng(0))


def test_an_event_without_its_recorded_subject_is_refused():
    fps, causes = 3.0, np.array([BACKGROUND] * 12 + [PARKED_VEHICLE] * 12 + [BACKGROUND] * 12)
    speeds, headings, blinkers = np.full(36, 8.0), np.zeros(36), np.full(36, NO_BLINKER)
    with pytest.raises(
        ValueError, match="'parked_vehicle' segment \\(frames 12 to 24\\) has no recorded color"
    ):
        cut_drive(causes, blinkers, speeds, headings, fps, np.random.default_rng(0))
    colors = np.where(causes == PARKED_VEHICLE, CAR_COLOR_NAMES.index("green"), -1)
    (parked,) = [
        s
        for s in cut_drive(causes, blinkers, speeds, headings, fps, np.random.default_rng(0), colors, None)
        if s.reason == "parked_vehicle"
    ]
    assert parked.color == "green"
    assert " green " in parked.justification
