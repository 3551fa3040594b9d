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

from dataclasses import dataclass, field

import numpy as np

from .labels import (
    BACKGROUND,
    CONGESTION,
    CROSSING_PEDESTRIAN,
    CROSSING_VEHICLE,
    LEFT_BLINKER,
    NO_BLINKER,
    PARKED_VEHICLE,
    RED_LIGHT,
    RIGHT_BLINKER,
    STOP_SIGN,
)

DT = 1 / 30
"""Seconds between two samples of the fine timeline (a 3 Hz frame every 10 samples)."""
LANE = 1.8
"""Offset of the right lane's centre from the road's centre line, in metres."""
SIDEWALK = 4.8
SHOULDER = -LANE - 1.8
"""Offset of a car parked on the right shoulder: the ego can pass it without leaving its lane."""
TURN_RADIUS = 6.0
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


@dataclass
class SceneObject:
    """Something the camera sees: its kind, footprint and position (route coordinates, maybe moving).

    ``s`` and ``offset`` are floats for a static object, or arrays indexed by the fine timeline's sample
    for a moving one (the last value holds after the array ends). The object is seen from sample
    ``start`` to ``stop``; a traffic light is red before sample ``green_from`` and green from it on.
    ``heading`` is relative to the route (0 along it, pi/2 across).
    """

    kind: str
    s: float | np.ndarray
    offset: float | np.ndarray
    heading: float = 0.0
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    green_from: int = 0
    start: int = 0
    stop: int | None = None


@dataclass
class Timeline:
    """The ego's script on a fine time grid, built episode by episode."""

    cruise_speed: float
    rng: np.random.Generator
    speed: list[np.ndarray] = field(default_factory=list)
    offset: list[np.ndarray] = field(default_factory=list)
    blinker: list[np.ndarray] = field(default_factory=list)
    label: list[np.ndarray] = field(default_factory=list)
    objects: list[SceneObject] = field(default_factory=list)
    turns: list[tuple[float, int]] = field(default_factory=list)
    crossings: list[float] = field(default_factory=list)
    samples: int = 0
    distance: float = 0.0
    current_speed: float = 0.0
    current_offset: float = -LANE

    def __post_init__(self) -> None:
        self.current_speed = self.cruise_speed

    def segment(
        self,
        seconds: float,
        speed: float | None = None,
        offset: float | None = None,
        label: int = BACKGROUND,
        blinker: int = NO_BLINKER,
    ) -> None:
        """Move the speed and the lane offset smoothly to new values over ``seconds``."""
        n = max(1, round(seconds / DT))
        ramp = smoothstep(np.arange(1, n + 1) / n)
        target_speed = self.current_speed if speed is None else speed
        target_offset = self.current_offset if offset is None else offset
        speeds = self.current_speed + (target_speed - self.current_speed) * ramp
        offsets = self.current_offset + (target_offset - self.current_offset) * ramp
        self.speed.append(speeds)
        self.offset.append(offsets)
        self.label.append(np.full(n, label, np.int64))
        self.blinker.append(np.full(n, blinker, np.int64))
        self.samples += n
        self.distance += float(speeds.sum() * DT)
        self.current_speed, self.current_offset = target_speed, target_offset

    def relabel(self, start: int, stop: int, label: int) -> None:
        """Give the samples ``[start, stop)`` a cause (used when the reaction spans several segments)."""
        labels = np.concatenate(self.label)
        labels[start:stop] = label
        self.label = [labels]

    def set_blinker(self, start: int, stop: int, state: int) -> None:
        blinkers = np.concatenate(self.blinker)
        blinkers[max(start, 0) : stop] = state
        self.blinker = [blinkers]

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "speed": np.concatenate(self.speed),
            "offset": np.concatenate(self.offset),
            "label": np.concatenate(self.label),
            "blinker": np.concatenate(self.blinker),
        }

    def distances(self) -> np.ndarray:
        """Distance travelled at every sample so far (metres along the route)."""
        return np.cumsum(np.concatenate(self.speed)) * DT


def smoothstep(u: np.ndarray) -> np.ndarray:
    """$3u^2 - 2u^3$: a ramp from 0 to 1 with zero slope at both ends (no jump in acceleration)."""
    return u * u * (3.0 - 2.0 * u)


def stopping_time(speed: float, deceleration: float) -> float:
    """Seconds a smoothstep braking needs so that its peak deceleration (1.5·v/T) is ``deceleration``."""
    return max(1.5 * speed / deceleration, 1.0)


@dataclass(frozen=True)
class ScenarioRates:
    """How often each kind of situation occurs (probabilities per episode or per quiet stretch)."""

    distractor_rate: float = 0.6
    ambiguity_rate: float = 0.15
    turn_rate: float = 0.35
    gap_seconds: tuple[float, float] = (7.0, 16.0)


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
    timeline.relabel(begin, go + round(1.0 / DT), label)
    return begin, rest, go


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
    _, _, go = stop_and_go(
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
    timeline.objects.append(
        SceneObject("car", distances + gap, -LANE, color=car_color(rng), start=start, stop=len(distances))
    )


def stop_sign(timeline: Timeline, rates: ScenarioRates) -> None:
    _, rest, go = stop_and_go(timeline, STOP_SIGN, wait=timeline.rng.uniform(1.0, 2.5))
    timeline.objects.append(SceneObject("stop_sign", rest + 2.5, -LANE - 2.6))
    timeline.crossings.append(rest + 7.0)
    maybe_turn_after(timeline, rest, go, rates)


def add_traffic_light(timeline: Timeline, at: float, green_from: int = 0) -> None:
    """A traffic light on the right kerb at ``at`` metres, red until sample ``green_from``."""
    timeline.objects.append(SceneObject("traffic_light", at, -LANE - 2.8, green_from=green_from))


def red_light(timeline: Timeline, rates: ScenarioRates) -> None:
    _, rest, go = stop_and_go(timeline, RED_LIGHT, wait=timeline.rng.uniform(2.0, 5.0))
    add_traffic_light(timeline, rest + LIGHT_AHEAD, green_from=go - round(0.4 / DT))
    timeline.crossings.append(rest + 7.0)
    maybe_turn_after(timeline, rest, go, rates)


def crossing_vehicle(timeline: Timeline, rates: ScenarioRates) -> None:
    rng = timeline.rng
    lowest = float(rng.choice([0.0, 0.0, 2.0]))
    _, rest, go = stop_and_go(timeline, CROSSING_VEHICLE, wait=1.0, lowest=lowest)
    timeline.segment(2.0)
    center = rest + 8.0
    timeline.crossings.append(center)
    # The car crosses the ego's path while the ego is slowest.
    samples = np.arange(timeline.samples)
    side = rng.choice([-1.0, 1.0])
    lateral = side * (samples - (go - round(0.5 / DT))) * DT * 8.0
    visible = np.abs(lateral) < 45.0
    first, last = int(np.argmax(visible)), int(len(visible) - np.argmax(visible[::-1]))
    timeline.objects.append(
        SceneObject("car", center, lateral, heading=np.pi / 2, color=car_color(rng), start=first, stop=last)
    )
    maybe_turn_after(timeline, rest, go, rates)


def crossing_pedestrian(timeline: Timeline, rates: ScenarioRates) -> None:
    rng = timeline.rng
    begin = timeline.samples
    braking = stopping_time(timeline.current_speed, 2.5)
    pace = rng.uniform(1.2, 1.6)
    # The pedestrian steps off the kerb as the ego starts braking and clears its lane before it goes.
    clear = (SIDEWALK + 0.3) / pace
    wait = max(clear - braking, 1.0) + 0.5
    _, rest, _ = stop_and_go(timeline, CROSSING_PEDESTRIAN, wait=wait)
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
        )
    )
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
    timeline.objects.append(SceneObject("car", car_at, parked_offset, color=car_color(rng)))
    return begin


def ambiguous_light_or_parked_car(timeline: Timeline) -> None:
    """A red light and a car on the shoulder before it; the driver reacts to one of them."""
    rng = timeline.rng
    begin = timeline.samples
    if rng.random() < 0.5:
        braking = stopping_time(timeline.current_speed, 2.5)
        # Where the ego will come to rest: the parked car is passed halfway through the braking.
        rest = timeline.distance + timeline.current_speed * braking / 2
        _, _, go = stop_and_go(timeline, RED_LIGHT, wait=rng.uniform(2.0, 4.0))
        add_traffic_light(timeline, rest + LIGHT_AHEAD, green_from=go - round(0.4 / DT))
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


CAR_COLORS = np.array(
    [
        [0.85, 0.85, 0.88],
        [0.15, 0.15, 0.18],
        [0.2, 0.3, 0.7],
        [0.9, 0.75, 0.1],
        [0.3, 0.55, 0.35],
        [0.55, 0.5, 0.45],
    ]
)


def car_color(rng: np.random.Generator) -> tuple[float, float, float]:
    r, g, b = CAR_COLORS[rng.integers(len(CAR_COLORS))] * rng.uniform(0.85, 1.1)
    return (float(r), float(g), float(b))


def clothes(rng: np.random.Generator) -> tuple[float, float, float]:
    r, g, b = rng.uniform(0.2, 0.9, size=3)
    return (float(r), float(g), float(b))
