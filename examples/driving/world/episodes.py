"""The episodes of a drive: each appends the ego's reaction to the timeline and places its causes.

See `.scenario` for how they make a drive.
"""

from __future__ import annotations

import numpy as np

from .labels import (
    CONGESTION,
    CROSSING_PEDESTRIAN,
    CROSSING_VEHICLE,
    LEFT_BLINKER,
    PARKED_VEHICLE,
    RED_LIGHT,
    RIGHT_BLINKER,
    STOP_SIGN,
)
from .timeline import (
    DT,
    LANE,
    SHOULDER,
    SIDEWALK,
    TURN_RADIUS,
    ScenarioRates,
    SceneObject,
    Timeline,
    car_color,
    car_paint,
    clothes,
    stopping_time,
)

LIGHT_AHEAD = 9.0
"""Distance from where the ego stops to the traffic light, on the far corner so it stays in view."""

EVENT_KINDS = (
    "congestion",
    "stop_sign",
    "red_light",
    "crossing_vehicle",
    "parked_vehicle",
    "crossing_pedestrian",
)


def side_index(offset_sign: float) -> int:
    """`.labels.SIDES` index of the side an offset of this sign is on (positive: left)."""
    return 0 if offset_sign > 0 else 1


def turn_at_intersection(timeline: Timeline, start_speed: float, blinker_lead: float = 4.0) -> None:
    """Slow down, turn 90° left or right (blinker on beforehand), and speed up on the new road."""
    rng = timeline.rng
    direction = LEFT_BLINKER if rng.random() < 0.5 else RIGHT_BLINKER
    begin = timeline.samples
    timeline.segment(3.0, speed=start_speed)
    arc_start = timeline.distance
    arc_seconds = (np.pi / 2 * TURN_RADIUS) / start_speed
    timeline.segment(arc_seconds)
    timeline.segment(4.0, speed=timeline.cruise_speed)
    timeline.turns.append((arc_start, direction))
    timeline.crossings.append(arc_start + TURN_RADIUS)
    timeline.set_blinker(
        begin - round((blinker_lead - 3.0) / DT), begin + round((3.0 + arc_seconds) / DT), direction
    )


def stop_and_go(
    timeline: Timeline, label: int, wait: float, deceleration: float = 2.5, lowest: float = 0.0
) -> tuple[int, float, int]:
    """Brake to ``lowest`` speed, wait, speed up again; label the reaction.

    Returns the sample where braking starts, the distance where the ego is slowest and the sample where
    it starts to move again.
    """
    begin = timeline.samples
    braking = stopping_time(timeline.current_speed - lowest, deceleration)
    timeline.segment(braking, speed=lowest)
    rest = timeline.distance
    timeline.segment(wait)
    go = timeline.samples
    timeline.segment(4.0, speed=timeline.cruise_speed)
    timeline.relabel(begin, reaction_end(go), label)
    return begin, rest, go


def reaction_end(go: int) -> int:
    """The sample after a stop's label: one second after the ego moves off, as HDD's annotators marked it."""
    return go + round(1.0 / DT)


def maybe_turn_after(timeline: Timeline, stop_at: float, go: int, rates: ScenarioRates) -> None:
    """After stopping at an intersection, maybe turn: the blinker, on while waiting, tells which way."""
    rng = timeline.rng
    if rng.random() >= rates.turn_rate:
        return
    direction = LEFT_BLINKER if rng.random() < 0.5 else RIGHT_BLINKER
    distances = timeline.distances()
    arc_start = stop_at + 1.0
    arc_end = arc_start + np.pi / 2 * TURN_RADIUS
    timeline.turns.append((arc_start, direction))
    end = int(np.searchsorted(distances, arc_end))
    timeline.set_blinker(go - round(4.0 / DT), end, direction)


def congestion(timeline: Timeline, rates: ScenarioRates) -> None:
    rng = timeline.rng
    approach = timeline.samples
    begin, _, go = stop_and_go(
        timeline, CONGESTION, wait=rng.uniform(2.0, 6.0), deceleration=rng.uniform(2.0, 3.0)
    )
    timeline.segment(4.0)
    distances, speeds = timeline.distances(), np.concatenate(timeline.speed)
    # The lead car keeps a speed-dependent gap: it closes in as both slow down and pulls away after.
    samples = np.arange(len(distances))
    gap = 6.5 + 2.0 * speeds
    gap = gap + np.clip(samples - (go + round(6.0 / DT)), 0, None) * DT * 4.0
    start = max(approach - round(8.0 / DT), 0)
    gap[:approach] = 6.5 + 2.0 * speeds[:approach] + (approach - samples[:approach]) * DT * 1.5
    color, paint = car_paint(rng)
    timeline.objects.append(
        SceneObject(
            "car", distances + gap, -LANE, color=color, start=start, stop=len(distances),
            explains=(begin, reaction_end(go)),
        )
    )  # fmt: skip
    timeline.describe_subject(begin, reaction_end(go), color=paint)


def stop_sign(timeline: Timeline, rates: ScenarioRates) -> None:
    begin, rest, go = stop_and_go(timeline, STOP_SIGN, wait=timeline.rng.uniform(1.0, 2.5))
    timeline.objects.append(
        SceneObject("stop_sign", rest + 2.5, -LANE - 2.6, explains=(begin, reaction_end(go)))
    )
    timeline.crossings.append(rest + 7.0)
    maybe_turn_after(timeline, rest, go, rates)


def add_traffic_light(
    timeline: Timeline, at: float, green_from: int = 0, explains: tuple[int, int] | None = None
) -> None:
    """A traffic light on the right kerb at ``at`` metres, red until sample ``green_from``, the cause
    of the labels over ``explains`` (`.timeline.SceneObject`)."""
    timeline.objects.append(
        SceneObject("traffic_light", at, -LANE - 2.8, green_from=green_from, explains=explains)
    )


def red_light(timeline: Timeline, rates: ScenarioRates) -> None:
    begin, rest, go = stop_and_go(timeline, RED_LIGHT, wait=timeline.rng.uniform(2.0, 5.0))
    add_traffic_light(
        timeline, rest + LIGHT_AHEAD, green_from=go - round(0.4 / DT), explains=(begin, reaction_end(go))
    )
    timeline.crossings.append(rest + 7.0)
    maybe_turn_after(timeline, rest, go, rates)


def crossing_vehicle(timeline: Timeline, rates: ScenarioRates) -> None:
    rng = timeline.rng
    lowest = float(rng.choice([0.0, 0.0, 2.0]))
    begin, rest, go = stop_and_go(timeline, CROSSING_VEHICLE, wait=1.0, lowest=lowest)
    timeline.segment(2.0)
    center = rest + 8.0
    timeline.crossings.append(center)
    # The car crosses the ego's path while the ego is slowest.
    samples = np.arange(timeline.samples)
    side = rng.choice([-1.0, 1.0])
    lateral = side * (samples - (go - round(0.5 / DT))) * DT * 8.0
    visible = np.abs(lateral) < 45.0
    first, last = int(np.argmax(visible)), int(len(visible) - np.argmax(visible[::-1]))
    color, paint = car_paint(rng)
    timeline.objects.append(
        SceneObject(
            "car", center, lateral, heading=np.pi / 2, color=color, start=first, stop=last,
            explains=(begin, reaction_end(go)),
        )
    )  # fmt: skip
    # It starts on the side opposite to its direction (offsets are positive to the left).
    timeline.describe_subject(begin, reaction_end(go), color=paint, side=side_index(-side))
    maybe_turn_after(timeline, rest, go, rates)


def crossing_pedestrian(timeline: Timeline, rates: ScenarioRates) -> None:
    rng = timeline.rng
    braking = stopping_time(timeline.current_speed, 2.5)
    pace = rng.uniform(1.2, 1.6)
    # The pedestrian steps off the kerb as the ego starts braking and clears its lane before it goes.
    clear = (SIDEWALK + 0.3) / pace
    wait = max(clear - braking, 1.0) + 0.5
    begin, rest, go = stop_and_go(timeline, CROSSING_PEDESTRIAN, wait=wait)
    samples = np.arange(timeline.samples + round(8.0 / DT))
    side = rng.choice([-1.0, 1.0])
    walked = np.clip((samples - begin) * DT * pace, 0.0, 2 * SIDEWALK)
    timeline.objects.append(
        SceneObject(
            "pedestrian",
            rest + 4.0,
            side * (walked - SIDEWALK),
            color=clothes(rng),
            start=max(begin - round(6.0 / DT), 0),
            stop=len(samples),
            explains=(begin, reaction_end(go)),
        )
    )
    timeline.describe_subject(begin, reaction_end(go), side=side_index(-side))
    timeline.crossings.append(rest + 4.0)


def parked_vehicle(timeline: Timeline, rates: ScenarioRates) -> None:
    swerve_around(timeline, parked_offset=-LANE - 0.2, label=PARKED_VEHICLE)


def swerve_around(timeline: Timeline, parked_offset: float, label: int) -> int:
    """Move into the other lane, pass the parked car, come back; returns the sample where it starts."""
    rng = timeline.rng
    begin = timeline.samples
    passing_speed = timeline.cruise_speed * rng.uniform(0.6, 0.85)
    timeline.segment(2.5, speed=passing_speed, offset=LANE * 0.5)
    car_at = timeline.distance + 4.0
    timeline.segment(10.0 / passing_speed)
    timeline.segment(2.5, speed=timeline.cruise_speed, offset=-LANE)
    timeline.relabel(begin, timeline.samples, label)
    color, paint = car_paint(rng)
    timeline.objects.append(
        SceneObject("car", car_at, parked_offset, color=color, explains=(begin, timeline.samples))
    )
    timeline.describe_subject(begin, timeline.samples, color=paint)
    return begin


def ambiguous_light_or_parked_car(timeline: Timeline) -> None:
    """A red light and a car on the shoulder before it; the driver reacts to one of them."""
    rng = timeline.rng
    begin = timeline.samples
    if rng.random() < 0.5:
        braking = stopping_time(timeline.current_speed, 2.5)
        # Where the ego will come to rest: the parked car is passed halfway through the braking.
        rest = timeline.distance + timeline.current_speed * braking / 2
        light_begin, _, go = stop_and_go(timeline, RED_LIGHT, wait=rng.uniform(2.0, 4.0))
        add_traffic_light(
            timeline, rest + LIGHT_AHEAD, green_from=go - round(0.4 / DT),
            explains=(light_begin, reaction_end(go)),
        )  # fmt: skip
        timeline.objects.append(SceneObject("car", rest - 14.0, SHOULDER, color=car_color(rng)))
        timeline.crossings.append(rest + 7.0)
    else:
        swerve_around(timeline, parked_offset=SHOULDER, label=PARKED_VEHICLE)
        car_at = timeline.objects[-1].s
        assert isinstance(car_at, float)
        add_traffic_light(timeline, car_at + 16.0, green_from=begin + round(1.5 / DT))
        timeline.crossings.append(car_at + 21.0)


EPISODES = {
    "congestion": congestion,
    "stop_sign": stop_sign,
    "red_light": red_light,
    "crossing_vehicle": crossing_vehicle,
    "parked_vehicle": parked_vehicle,
    "crossing_pedestrian": crossing_pedestrian,
}
