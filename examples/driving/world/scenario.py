"""Scripted drives: the ego's speed and lane offset over time, the objects it meets and why it reacts.

A drive is a sequence of episodes along a route. Each episode appends a few *segments* to the ego's
timeline (the speed and the lateral offset move smoothly to new values over a few seconds, with a
smoothstep profile, so acceleration stays within ±3 m/s²), places the objects that explain the reaction
where the reaction needs them (the red light on the far corner of the intersection where the ego stops), and
marks the frames of the reaction with its cause, from its onset until the ego is moving again, as HDD's
annotators did. Everything is in route coordinates: ``s`` metres along the route's centre line and a
lateral offset in metres, positive to the left. The ego drives in the right lane, at offset ``-LANE``.

Episodes:

- the six causes: *congestion* (a lead car slows down and stops, the ego stops behind it), *stop sign*
  (stop at the line, then go), *red light* (stop, wait for green), *crossing vehicle* (slow down or stop
  while a car crosses the intersection), *parked vehicle* (swerve around a car parked in the lane),
  *crossing pedestrian* (stop while a pedestrian crosses);
- *turns* at intersections, announced by the blinker from a few seconds before: nothing in the frames
  says whether the ego will turn, the blinker does;
- *distractors* that cause nothing: a green light, a pedestrian on the sidewalk, a car parked on the
  other side of the road;
- *ambiguous scenes*: a red light ahead and a car parked on the shoulder before it. Either the driver
  stops for the light (label: red light), or the light is about to turn green and the driver swerves
  wide around the car (label: parked vehicle). The frames at the onset of the reaction are the same; only
  the ego's motion (its trajectory) tells which object it reacted to.
"""

from __future__ import annotations

import numpy as np

from .episodes import (
    EPISODES,
    EVENT_KINDS,
    add_traffic_light,
    ambiguous_light_or_parked_car,
    turn_at_intersection,
)
from .timeline import DT, LANE, SIDEWALK, ScenarioRates, SceneObject, Timeline, car_color, clothes

__all__ = ["ScenarioRates", "SceneObject", "Timeline", "build_timeline"]


def build_timeline(
    seconds: float, cruise_speed: float, rates: ScenarioRates, rng: np.random.Generator
) -> Timeline:
    """Script a drive of at least ``seconds``: quiet stretches (maybe with a distractor) between events."""
    timeline = Timeline(cruise_speed=cruise_speed, rng=rng)
    timeline.segment(2.0)
    # Events are dealt from shuffled decks of all six kinds, so every drive meets most of them.
    deck: list[str] = []
    while timeline.samples * DT < seconds:
        quiet_stretch(timeline, rng.uniform(*rates.gap_seconds), rates)
        if rng.random() < rates.ambiguity_rate:
            ambiguous_light_or_parked_car(timeline)
            continue
        if not deck:
            deck = [str(kind) for kind in rng.permutation(EVENT_KINDS)]
        EPISODES[deck.pop()](timeline, rates)
    quiet_stretch(timeline, 4.0, ScenarioRates(distractor_rate=0.0, turn_rate=0.0))
    return timeline


def quiet_stretch(timeline: Timeline, seconds: float, rates: ScenarioRates) -> None:
    """Cruise; maybe meet a distractor or turn at a plain intersection on the way."""
    rng = timeline.rng
    half = seconds / 2
    timeline.segment(half, speed=timeline.cruise_speed * rng.uniform(0.85, 1.1))
    roll = rng.random()
    if roll < rates.distractor_rate:
        distractor = ("green_light", "sidewalk_pedestrian", "parked_other_side")[rng.integers(3)]
        ahead = timeline.distance + rng.uniform(20.0, 35.0)
        if distractor == "green_light":
            add_traffic_light(timeline, ahead)
            timeline.crossings.append(ahead + 5.0)
        elif distractor == "sidewalk_pedestrian":
            # Standing, or walking along the sidewalk, never onto the road.
            now, horizon = timeline.samples, round(60.0 / DT)
            walk = rng.choice([-1.0, 0.0, 1.0]) * 1.3 * (np.arange(now + horizon) - now) * DT
            side = float(rng.choice([1.0, -1.0]))
            timeline.objects.append(
                SceneObject(
                    "pedestrian", ahead + walk, side * SIDEWALK, color=clothes(rng), stop=now + horizon
                )
            )
        else:
            timeline.objects.append(SceneObject("car", ahead, LANE + 0.6, color=car_color(rng)))
    if roll > 1 - rates.turn_rate:
        turn_at_intersection(timeline, start_speed=5.0)
    timeline.segment(half, speed=timeline.cruise_speed)
