"""The synthetic driving world: whole drives rendered from a front camera, with HDD-style labels.

A drive is scripted (`.scenario`), laid on a route (`.route`), driven by the ego at 30 Hz and
filmed at 3 Hz like HDD (`.render`). Per frame it records what HDD records: the cause label, the
blinker state and the ego trajectory as 13 points — 6 past, the current one, 6 future (±2 s) — in
metres in the ego frame at that frame: ``y`` forward, ``x`` lateral, positive to the left (HDD's
convention), so point 6 is always ``(0, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .render import CAR_LENGTH, CAR_WIDTH, Appearance, Camera, Sprite, render_frame, sprite_box
from .route import Route, build_route, road_segments
from .scenario import build_timeline
from .timeline import DT, ScenarioRates, SceneObject

HORIZON_FRAMES = 6
"""Trajectory points on each side of the current one (2 s at 3 Hz)."""


@dataclass(frozen=True)
class WorldConfig:
    """What the world looks like and how often things happen in it."""

    height: int = 36
    width: int = 64
    fps: float = 3.0
    drive_seconds: float = 120.0
    cruise_speed: float = 10.0
    rates: ScenarioRates = field(default_factory=ScenarioRates)

    def __post_init__(self) -> None:
        if self.height < 8 or self.width < 8:
            raise ValueError(
                f"WorldConfig: frames must be at least 8x8 pixels, got {self.height}x{self.width}"
            )
        samples_per_frame = 1 / (self.fps * DT)
        if abs(samples_per_frame - round(samples_per_frame)) > 1e-9:
            raise ValueError(f"WorldConfig: fps must divide {1 / DT:g} Hz, got {self.fps}")

    @property
    def samples_per_frame(self) -> int:
        return round(1 / (self.fps * DT))


@dataclass(frozen=True)
class Drive:
    """One rendered drive: ``n`` frames and their labels."""

    frames: np.ndarray
    """``(n, height, width, 3)`` uint8 RGB."""
    causes: np.ndarray
    """``(n,)`` int64 cause class (see :data:`.labels.CAUSES`)."""
    blinkers: np.ndarray
    """``(n,)`` int64 blinker state (see :data:`.labels.BLINKERS`)."""
    trajectories: np.ndarray
    """``(n, 13, 2)`` float32 ego-frame ``(x, y)`` points at ``t-6 … t+6`` frames, metres."""
    speeds: np.ndarray
    """``(n,)`` float32 ego speed over the ground, m/s."""
    headings: np.ndarray
    """``(n,)`` float32 ego heading in the world, radians, unwrapped (counter-clockwise, so left is up)."""
    positions: np.ndarray
    """``(n, 2)`` float32 ego position in the world, metres."""
    subject_colors: np.ndarray
    """``(n,)`` int64: the paint (`.labels.CAR_COLOR_NAMES`) of the car a reaction is about, else -1."""
    subject_sides: np.ndarray
    """``(n,)`` int64: the side (`.labels.SIDES`) a crossing road user comes from, else -1."""
    cause_boxes: np.ndarray
    """``(n, 4)`` float32: the box ``(top, bottom, left, right)`` in pixels around the object a frame's
    cause is about (`.render.sprite_box`), NaN where the frame has no cause or its object is out of view."""


def ego_poses(route: Route, distance: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions and headings of the ego on the fine timeline."""
    position = route.to_world(distance, offset)
    _, theta = route.pose(distance)
    # Heading follows the lane change: the route's heading plus the angle of the lateral motion.
    lateral_speed = np.gradient(offset) / DT
    speed = np.gradient(distance) / DT
    return position, theta + np.arctan2(lateral_speed, np.maximum(speed, 0.5))


def ground_speed(positions: np.ndarray) -> np.ndarray:
    """The ego's speed over the ground (in a turn it differs from the centre line's by the lane offset)."""
    return np.linalg.norm(np.gradient(positions, DT, axis=0), axis=-1)


def to_ego_frame(points: np.ndarray, position: np.ndarray, heading: float) -> np.ndarray:
    """World points ``(…, 2)`` in the ego frame as ``(x lateral left, y forward)``."""
    relative = points - position
    forward = relative @ np.array([np.cos(heading), np.sin(heading)])
    left = relative @ np.array([-np.sin(heading), np.cos(heading)])
    return np.stack([left, forward], axis=-1)


def value_at(value: float | np.ndarray, sample: int) -> float:
    if isinstance(value, np.ndarray):
        return float(value[min(sample, len(value) - 1)])
    return float(value)


def sprites_at(
    objects: list[SceneObject], route: Route, sample: int, position: np.ndarray, heading: float
) -> list[Sprite]:
    sprites = []
    for obj in objects:
        if sample < obj.start or (obj.stop is not None and sample >= obj.stop):
            continue
        s, offset = value_at(obj.s, sample), value_at(obj.offset, sample)
        world = route.to_world(s, offset)
        lateral, forward = to_ego_frame(world, position, heading)
        width = 1.0
        if obj.kind == "car":
            angle = float(route.pose(s)[1]) + obj.heading - heading
            width = abs(CAR_LENGTH * np.sin(angle)) + abs(CAR_WIDTH * np.cos(angle))
        cause = obj.explains is not None and obj.explains[0] <= sample < obj.explains[1]
        sprites.append(
            Sprite(
                obj.kind, float(lateral), float(forward), width, obj.color, sample >= obj.green_from, cause
            )
        )
    return sprites


def cause_box(camera: Camera, sprites: list[Sprite]) -> np.ndarray:
    """``(4,)`` float32: `sprite_box` of the sprite a frame's cause is about, NaN if none is in view."""
    for sprite in sprites:
        box = sprite_box(camera, sprite) if sprite.cause else None
        if box is not None:
            return np.array(box, np.float32)
    return np.full(4, np.nan, np.float32)


def simulate_drive(config: WorldConfig, seed: int | np.random.SeedSequence) -> Drive:
    """Script, drive and film one drive of ``config.drive_seconds``; the same seed gives the same drive."""
    rng = np.random.default_rng(seed)
    lead = HORIZON_FRAMES * config.samples_per_frame
    timeline = build_timeline(config.drive_seconds + 2 * lead * DT, config.cruise_speed, config.rates, rng)
    script = timeline.arrays()
    distance = np.cumsum(script["speed"]) * DT
    route = build_route(float(distance[-1]) + 60.0, timeline.turns)
    segments, along = road_segments(route, timeline.crossings, timeline.turns)
    positions, headings = ego_poses(route, distance, script["offset"])

    n = int(config.drive_seconds * config.fps)
    samples = lead + np.arange(n) * config.samples_per_frame
    window = np.arange(-HORIZON_FRAMES, HORIZON_FRAMES + 1) * config.samples_per_frame
    camera = Camera(config.height, config.width)
    ground = camera.ground_points()
    appearance = Appearance.sample(rng)
    frames = np.empty((n, config.height, config.width, 3), np.uint8)
    trajectories = np.empty((n, len(window), 2), np.float32)
    boxes = np.empty((n, 4), np.float32)
    for i, sample in enumerate(samples):
        position, heading = positions[sample], float(headings[sample])
        trajectories[i] = to_ego_frame(positions[sample + window], position, heading)
        sprites = sprites_at(timeline.objects, route, int(sample), position, heading)
        frames[i] = render_frame(camera, ground, position, heading, segments, along, sprites, appearance, rng)
        boxes[i] = cause_box(camera, sprites)
    return Drive(
        frames=frames,
        causes=script["label"][samples],
        blinkers=script["blinker"][samples],
        trajectories=trajectories,
        speeds=ground_speed(positions)[samples].astype(np.float32),
        headings=np.unwrap(headings[samples]).astype(np.float32),
        positions=positions[samples].astype(np.float32),
        subject_colors=script["subject_color"][samples],
        subject_sides=script["subject_side"][samples],
        cause_boxes=boxes,
    )
