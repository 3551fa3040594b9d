"""The sentences of the synthetic BDD-X: actions and justifications, several wordings for each event.

BDD-X annotators wrote an *action* ("the car slows down") and a *justification* ("because the light is
red") for each segment of a video, in their own words. Here a small grammar plays the annotators: every
kind of action and every reason has several phrasings built from interchangeable parts, and each segment
draws one of them with the drive's seeded generator, so the same event has several valid sentences and a
caption model cannot score 100 by memorising one string per event.

A justification names what the driving decision does not need: the paint of the car the ego reacts to
(``{color}``) and the side a crossing car or pedestrian comes from (``{side}``). The ego brakes the same
for a blue car as for a white one, from the left as from the right; only the frames tell which, so a
justification needs the scene as well as the decision, as the paper argues of real ones.
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = [
    "ACTIONS",
    "JUSTIFICATIONS",
    "MAX_WORDS",
    "SUBJECTS",
    "action_sentence",
    "details_of",
    "justification_sentence",
]

MAX_WORDS = 20
"""Sentences longer than this are left out, as the BDD-X preprocessing does."""

SUBJECTS = ("the car", "the vehicle", "the ego car")


def _expand(*parts: tuple[str, ...]) -> tuple[str, ...]:
    """Every combination of one choice per part, joined by spaces (empty choices dropped)."""
    return tuple(" ".join(word for word in words if word) for words in itertools.product(*parts))


ACTIONS: dict[str, tuple[str, ...]] = {
    "stop": _expand(("stops", "comes to a stop", "brakes to a stop", "slows to a stop")),
    "stopped": _expand(("is stopped", "remains stopped", "waits", "stays still")),
    "slow": _expand(("slows down", "decelerates", "brakes", "reduces its speed")),
    "start": _expand(("starts moving", "begins to move", "pulls forward", "moves off")),
    "accelerate": _expand(("accelerates", "speeds up", "picks up speed")),
    "cruise": _expand(("drives forward", "moves forward", "continues forward", "drives down the road")),
    "turn_left": _expand(("turns", "makes a turn", "steers"), ("left", "to the left")),
    "turn_right": _expand(("turns", "makes a turn", "steers"), ("right", "to the right")),
    "swerve": _expand(
        ("swerves", "veers", "moves over", "steers"), ("left", "to the left", "into the left lane")
    ),
}
"""Action kinds, from the ego's motion over the segment (see `.segments`), and their phrasings."""

_BECAUSE = ("because", "since", "as")
JUSTIFICATIONS: dict[str, tuple[str, ...]] = {
    "red_light": _expand(
        _BECAUSE, ("the light is red", "the traffic light is red", "the light ahead is red")
    ),
    "stop_sign": _expand(
        _BECAUSE, ("there is a stop sign", "there is a stop sign ahead", "it is at a stop sign")
    ),
    "congestion": _expand(
        _BECAUSE,
        ("the {color} car ahead", "the {color} car in front", "the {color} vehicle ahead"),
        ("is stopped", "has stopped", "is stopping"),
    ),
    "crossing_vehicle": _expand(
        _BECAUSE,
        ("a {color} car", "a {color} vehicle"),
        ("is crossing from the {side}", "crosses from the {side}", "comes from the {side}"),
    ),
    "parked_vehicle": _expand(
        _BECAUSE,
        ("a {color} car", "a {color} vehicle"),
        ("is parked in its lane", "is parked ahead", "blocks the lane"),
    ),
    "crossing_pedestrian": _expand(
        _BECAUSE,
        ("a pedestrian", "a person", "someone"),
        ("is crossing from the {side}", "walks across from the {side}", "steps out from the {side}"),
    ),
    "turn": _expand(
        ("to", "in order to"), ("turn at the intersection", "make a turn", "take the next street")
    ),
    "route": _expand(("to", "in order to"), ("follow its route", "follow the road", "stay on its route")),
    "clear": _expand(
        _BECAUSE,
        (
            "the road is clear",
            "the road ahead is clear",
            "there is no traffic ahead",
            "traffic is moving freely",
        ),
    ),
    "green_light": _expand(
        _BECAUSE, ("the light turned green", "the light is now green", "the light changed to green")
    ),
    "stop_sign_done": _expand(
        _BECAUSE, ("the intersection is clear", "it has stopped at the stop sign", "no car is coming")
    ),
    "traffic_moving": _expand(
        _BECAUSE, ("traffic is moving again", "the car ahead started moving", "the traffic ahead cleared")
    ),
    "vehicle_passed": _expand(
        _BECAUSE, ("the crossing car has passed", "the intersection is now clear", "the other car is gone")
    ),
    "pedestrian_passed": _expand(
        _BECAUSE, ("the pedestrian has crossed", "the street is clear again", "the person has crossed")
    ),
    "parked_passed": _expand(
        ("to", "in order to"), ("return to its lane", "get back into its lane", "move back to the right")
    ),
}
"""Reasons, from the segment's cause and what came before it (see `.segments`), and their phrasings."""


def action_sentence(kind: str, rng: np.random.Generator) -> str:
    """One phrasing of an action, with a subject: ``"the vehicle slows down"``."""
    return f"{SUBJECTS[rng.integers(len(SUBJECTS))]} {ACTIONS[kind][rng.integers(len(ACTIONS[kind]))]}"


def justification_sentence(
    reason: str, rng: np.random.Generator, color: str | None = None, side: str | None = None
) -> str:
    """One phrasing of a reason, its subject's paint and side filled in: ``"because a blue car is crossing
    from the left"``. A reason whose phrasings name a detail needs it."""
    choices = JUSTIFICATIONS[reason]
    phrasing = choices[rng.integers(len(choices))]
    for slot, value in (("color", color), ("side", side)):
        if "{" + slot + "}" in phrasing and value is None:
            raise ValueError(f"justification {reason!r} names the subject's {slot}, and none was given")
    return phrasing.format(color=color, side=side)


def details_of(reason: str) -> tuple[str, ...]:
    """The details (``color``, ``side``) that any phrasing of ``reason`` names."""
    phrasings = JUSTIFICATIONS[reason]
    return tuple(slot for slot in ("color", "side") if any("{" + slot + "}" in p for p in phrasings))
