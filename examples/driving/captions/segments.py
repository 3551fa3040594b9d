"""Drives cut into BDD-X-style segments, each with an action and a justification written from what happens.

A segment is a stretch of frames with one action (from the ego's motion over it: its speeds and the turn
of its heading) and one reason (from the cause annotated on its frames, or, on background frames, from
the blinker and from the event just before: the ego that starts again after a red light does so because
the light turned green). Event segments follow the annotated cause runs; background stretches are cut
at turns and into pieces of 4 to 8 seconds. A background stretch where the ego slows down for no
annotated reason gets no segment, as an annotator would have nothing to say about it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..world.labels import (
    BACKGROUND,
    CAR_COLOR_NAMES,
    CONGESTION,
    CROSSING_PEDESTRIAN,
    CROSSING_VEHICLE,
    NO_BLINKER,
    NO_DETAIL,
    PARKED_VEHICLE,
    RED_LIGHT,
    SIDES,
    STOP_SIGN,
)
from .grammar import MAX_WORDS, action_sentence, details_of, justification_sentence

__all__ = ["Segment", "action_kind", "cut_drive"]

CAUSE_REASONS = {
    CONGESTION: "congestion",
    STOP_SIGN: "stop_sign",
    RED_LIGHT: "red_light",
    CROSSING_VEHICLE: "crossing_vehicle",
    PARKED_VEHICLE: "parked_vehicle",
    CROSSING_PEDESTRIAN: "crossing_pedestrian",
}
# Why the ego moves on right after an event of each cause.
AFTER_REASONS = {
    CONGESTION: "traffic_moving",
    STOP_SIGN: "stop_sign_done",
    RED_LIGHT: "green_light",
    CROSSING_VEHICLE: "vehicle_passed",
    PARKED_VEHICLE: "parked_passed",
    CROSSING_PEDESTRIAN: "pedestrian_passed",
}
STOPPED_SPEED = 0.5
"""m/s below which the ego counts as stopped."""
TURN_DEGREES = 45.0
"""A heading change above this over a segment is a turn (the world's turns are 90 degrees)."""
TURN_RATE = np.radians(8.0)
"""rad/s of heading change above which a frame is part of a turn."""


@dataclass(frozen=True)
class Segment:
    """Frames ``[start, stop)`` of one drive, what the ego does there and why."""

    start: int
    stop: int
    action: str
    reason: str
    action_text: str
    justification: str
    color: str | None = None
    """The paint of the car the justification names, if it names one."""
    side: str | None = None
    """The side the justification says a road user comes from, if it says one."""


def action_kind(speeds: np.ndarray, headings: np.ndarray, cause: int) -> str:
    """The action of a stretch, from its speeds (m/s) and headings (radians, unwrapped, left positive)."""
    turn = float(np.degrees(headings[-1] - headings[0]))
    if abs(turn) > TURN_DEGREES:
        return "turn_left" if turn > 0 else "turn_right"
    if cause == PARKED_VEHICLE:
        return "swerve"
    first, last = float(speeds[0]), float(speeds[-1])
    if float(speeds.max()) < STOPPED_SPEED:
        return "stopped"
    if float(speeds.min()) < STOPPED_SPEED and first > 2.0:
        return "stop"
    if first < STOPPED_SPEED and last > 1.0:
        return "start"
    if last < 0.75 * first - 0.5:
        return "slow"
    if last > 1.25 * first + 0.5:
        return "accelerate"
    return "cruise"


def _runs(values: np.ndarray) -> list[tuple[int, int, int]]:
    """``(value, start, stop)`` of each maximal run of equal values."""
    edges = np.flatnonzero(np.diff(values)) + 1
    bounds = np.concatenate([[0], edges, [len(values)]])
    return [(int(values[a]), int(a), int(b)) for a, b in itertools.pairwise(bounds)]


def _background_pieces(
    start: int, stop: int, turning: np.ndarray, fps: float, rng: np.random.Generator
) -> list[tuple[int, int]]:
    """A background stretch cut at its turns, then into pieces of 4 to 8 s; pieces under 2 s are dropped."""
    pieces = []
    for is_turn, a, b in _runs(turning[start:stop].astype(np.int64)):
        a, b = a + start, b + start
        if is_turn:
            pieces.append((a, b))
            continue
        while b - a > 0:
            length = int(rng.integers(round(4 * fps), round(8 * fps) + 1))
            end = b if b - (a + length) < round(4 * fps) else a + length
            pieces.append((a, end))
            a = end
    return [(a, b) for a, b in pieces if b - a >= round(2 * fps)]


def cut_drive(
    causes: np.ndarray,
    blinkers: np.ndarray,
    speeds: np.ndarray,
    headings: np.ndarray,
    fps: float,
    rng: np.random.Generator,
    subject_colors: np.ndarray | None = None,
    subject_sides: np.ndarray | None = None,
) -> list[Segment]:
    """The segments of one drive, in time order, each with a sentence drawn from the grammar; an event's
    justification names its subject's paint and side from ``subject_colors``/``subject_sides`` (per frame,
    `.world.labels` indices, -1 for none), which a reason that names them needs."""
    rate = np.abs(np.gradient(headings)) * fps
    turning = rate > TURN_RATE
    segments = []
    previous_cause = BACKGROUND
    for cause, start, stop in _runs(causes):
        pieces = (
            [(start, stop)] if cause != BACKGROUND else _background_pieces(start, stop, turning, fps, rng)
        )
        for index, (a, b) in enumerate(pieces):
            action = action_kind(speeds[a:b], headings[a:b], cause)
            reason = _reason(cause, action, bool((blinkers[a:b] != NO_BLINKER).any()), previous_cause, index)
            if reason is None:
                continue
            details = _subject(reason, a, b, subject_colors, subject_sides)
            text, why = action_sentence(action, rng), justification_sentence(reason, rng, **details)
            if len(f"{text} {why}".split()) <= MAX_WORDS:
                segments.append(Segment(a, b, action, reason, text, why, **details))
        previous_cause = cause
    return segments


def _subject(
    reason: str, a: int, b: int, colors: np.ndarray | None, sides: np.ndarray | None
) -> dict[str, str | None]:
    """The paint and side that ``reason``'s phrasings name, as recorded on frames ``[a, b)``."""
    details: dict[str, str | None] = {}
    for slot, per_frame, names in (("color", colors, CAR_COLOR_NAMES), ("side", sides, SIDES)):
        if slot not in details_of(reason):
            continue
        recorded = [] if per_frame is None else [v for v in per_frame[a:b].tolist() if v != NO_DETAIL]
        if not recorded:
            raise ValueError(f"a {reason!r} segment (frames {a} to {b}) has no recorded {slot} to name")
        details[slot] = names[max(set(recorded), key=recorded.count)]
    return details


def _reason(cause: int, action: str, blinking: bool, previous_cause: int, index: int) -> str | None:
    if cause != BACKGROUND:
        return CAUSE_REASONS[cause]
    if action.startswith("turn"):
        return "route"
    if blinking:
        return "turn"
    if index == 0 and previous_cause != BACKGROUND and action in ("start", "accelerate", "cruise", "swerve"):
        return AFTER_REASONS[previous_cause]
    if action in ("accelerate", "cruise"):
        return "clear"
    return None
