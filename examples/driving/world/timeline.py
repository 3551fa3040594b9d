"""The ego's script on a fine time grid, and the objects it meets, in route coordinates.

``s`` is metres along the route's centre line and the lateral offset is in metres, positive to the
left; the ego drives in the right lane, at offset ``-LANE``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .labels import BACKGROUND, NO_BLINKER, NO_DETAIL

DT = 1 / 30
"""Seconds between two samples of the fine timeline (a 3 Hz frame every 10 samples)."""
LANE = 1.8
"""Offset of the right lane's centre from the road's centre line, in metres."""
SIDEWALK = 4.8
SHOULDER = -LANE - 1.8
"""Offset of a car parked on the right shoulder: the ego can pass it without leaving its lane."""
TURN_RADIUS = 6.0


@dataclass
class SceneObject:
    """Something the camera sees: its kind, footprint and position (route coordinates, maybe moving).

    ``s`` and ``offset`` are floats for a static object, or arrays indexed by the fine timeline's sample
    for a moving one (the last value holds after the array ends). The object is seen from sample
    ``start`` to ``stop``; a traffic light is red before sample ``green_from`` and green from it on.
    ``heading`` is relative to the route (0 along it, pi/2 across). ``explains`` is ``[start, stop)``,
    the samples whose cause label is about this object (its reaction), or None.
    """

    kind: str
    s: float | np.ndarray
    offset: float | np.ndarray
    heading: float = 0.0
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    green_from: int = 0
    start: int = 0
    stop: int | None = None
    explains: tuple[int, int] | None = None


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
    subjects: list[tuple[int, int, int, int]] = field(default_factory=list)
    """``(start, stop, colour, side)``: the road user a reaction is about, over samples ``[start, stop)``."""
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

    def describe_subject(self, start: int, stop: int, color: int = NO_DETAIL, side: int = NO_DETAIL) -> None:
        """Record what the reaction over samples ``[start, stop)`` is about: the paint of the car
        (`.labels.CAR_COLOR_NAMES`) and the side a crossing road user comes from (`.labels.SIDES`)."""
        self.subjects.append((start, stop, color, side))

    def arrays(self) -> dict[str, np.ndarray]:
        colors = np.full(self.samples, NO_DETAIL, np.int64)
        sides = np.full(self.samples, NO_DETAIL, np.int64)
        for start, stop, color, side in self.subjects:
            colors[start:stop], sides[start:stop] = color, side
        return {
            "speed": np.concatenate(self.speed),
            "offset": np.concatenate(self.offset),
            "label": np.concatenate(self.label),
            "blinker": np.concatenate(self.blinker),
            "subject_color": colors,
            "subject_side": sides,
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
    return car_paint(rng)[0]


def car_paint(rng: np.random.Generator) -> tuple[tuple[float, float, float], int]:
    """A car's colour and the index of its paint's name in `.labels.CAR_COLOR_NAMES` (the same draws as
    `car_color`, so recording the name changes no drive)."""
    index = int(rng.integers(len(CAR_COLORS)))
    r, g, b = CAR_COLORS[index] * rng.uniform(0.85, 1.1)
    return (float(r), float(g), float(b)), index


def clothes(rng: np.random.Generator) -> tuple[float, float, float]:
    r, g, b = rng.uniform(0.2, 0.9, size=3)
    return (float(r), float(g), float(b))
