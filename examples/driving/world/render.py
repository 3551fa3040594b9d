"""A front camera: perspective ground (road, lane marks, kerbs, textured grass) and upright objects.

The camera sits 1.4 m above the ground, looking along the ego's heading, with a pinhole model. Ground
pixels are traced back to the ground plane once (their ego-frame position only depends on the camera),
then moved to the world at each frame and coloured by their distance to the nearest road centre line;
lane marks and the grass texture are fixed in the world, so they flow past as the ego moves. Objects are
drawn far to near as upright boxes with anti-aliased edges, so that a traffic light 40 m away is a
fraction of a pixel that still shows its colour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CAMERA_HEIGHT = 1.4
FIELD_OF_VIEW = np.deg2rad(70.0)
HORIZON = 0.4
"""Row of the horizon as a fraction of the image height (the camera looks slightly down)."""
FAR = 90.0
ROAD_HALF_WIDTH = 3.6
KERB_WIDTH = 1.6


@dataclass(frozen=True)
class Camera:
    height: int
    width: int

    @property
    def focal(self) -> float:
        return self.width / 2 / np.tan(FIELD_OF_VIEW / 2)

    @property
    def center(self) -> tuple[float, float]:
        return self.height * HORIZON, self.width / 2

    def ground_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Pixel indices below the horizon and their ground position ``(lateral, forward)`` in metres."""
        rows, cols = np.mgrid[0 : self.height, 0 : self.width] + 0.5
        cy, cx = self.center
        below = rows > cy + 0.5
        forward = self.focal * CAMERA_HEIGHT / (rows[below] - cy)
        lateral = -(cols[below] - cx) * forward / self.focal
        return np.flatnonzero(below), np.stack([lateral, forward], axis=-1)


@dataclass(frozen=True)
class Appearance:
    """Colours of one drive (weather and time of day vary between drives)."""

    sky: np.ndarray
    grass: np.ndarray
    asphalt: np.ndarray
    kerb: np.ndarray
    brightness: float

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Appearance:
        return cls(
            sky=np.array([0.55, 0.7, 0.9]) * rng.uniform(0.8, 1.1),
            grass=np.array([0.25, 0.5, 0.2]) * rng.uniform(0.7, 1.2, size=3),
            asphalt=np.full(3, rng.uniform(0.28, 0.4)),
            kerb=np.full(3, rng.uniform(0.6, 0.72)),
            brightness=float(rng.uniform(0.75, 1.1)),
        )


# Parts of each kind of object: (width m, bottom m, top m, colour or None for the object's own colour).
PARTS: dict[str, list[tuple[float, float, float, tuple[float, float, float] | None]]] = {
    "car": [(1.0, 0.2, 1.45, None), (0.8, 0.85, 1.35, (0.12, 0.14, 0.18))],
    "pedestrian": [
        (0.45, 0.0, 1.0, (0.15, 0.15, 0.25)),
        (0.7, 1.0, 1.65, None),
        (0.4, 1.65, 2.0, (0.9, 0.7, 0.55)),
    ],
    "stop_sign": [
        (0.15, 0.0, 1.9, (0.35, 0.35, 0.35)),
        (1.3, 1.9, 3.2, (0.85, 0.05, 0.05)),
        (1.0, 2.45, 2.65, (1, 1, 1)),
    ],
    "traffic_light": [(0.2, 0.0, 3.0, (0.3, 0.3, 0.3)), (1.0, 3.0, 4.9, (0.05, 0.05, 0.05))],
}
CAR_LENGTH, CAR_WIDTH = 4.4, 1.8
LAMP_OFF = (0.2, 0.2, 0.2)
RED_LAMP, GREEN_LAMP = (1.0, 0.1, 0.05), (0.1, 1.0, 0.3)


@dataclass(frozen=True)
class Sprite:
    """An object as the camera sees it now: ego-frame position, visible width, colours, lamp state."""

    kind: str
    lateral: float
    forward: float
    width: float
    color: tuple[float, float, float]
    green: bool = False
    cause: bool = False
    """Whether the ego's reaction at this frame is about this object (its label's cause)."""


def render_frame(
    camera: Camera,
    ground: tuple[np.ndarray, np.ndarray],
    position: np.ndarray,
    heading: float,
    segments: np.ndarray,
    along: np.ndarray,
    sprites: list[Sprite],
    appearance: Appearance,
    rng: np.random.Generator,
) -> np.ndarray:
    """One RGB frame ``(height, width, 3)`` uint8 seen from ``position`` looking along ``heading``."""
    # Sky everywhere first (fading towards the horizon), then the ground pixels over it.
    fade = np.clip(1.0 - 0.2 * np.arange(camera.height) / max(camera.center[0], 1.0), 0.8, 1.0)
    image = np.repeat(appearance.sky[None, None, :] * fade[:, None, None], camera.width, axis=1)
    pixels, local = ground
    image.reshape(-1, 3)[pixels] = ground_colors(local, position, heading, segments, along, appearance)
    for sprite in sorted(sprites, key=lambda sprite: -sprite.forward):
        draw_sprite(image, camera, sprite)
    image *= appearance.brightness
    image += rng.normal(0.0, 0.015, image.shape)
    return (np.clip(image, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


def ground_colors(
    local: np.ndarray,
    position: np.ndarray,
    heading: float,
    segments: np.ndarray,
    along: np.ndarray,
    appearance: Appearance,
) -> np.ndarray:
    forward = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-forward[1], forward[0]])
    world = position + local[:, :1] * left + local[:, 1:] * forward
    start, direction = segments[:, 0], segments[:, 1] - segments[:, 0]
    length = np.sqrt((direction**2).sum(-1))
    unit = direction / length[:, None]
    near = point_segment_distance(position[None], start, unit, length)[0] < FAR + 10
    start, unit, length, along = start[near], unit[near], length[near], along[near]
    rel_x = world[:, None, 0] - start[None, :, 0]
    rel_y = world[:, None, 1] - start[None, :, 1]
    t = np.clip(rel_x * unit[:, 0] + rel_y * unit[:, 1], 0.0, length)
    distance = (rel_x - t * unit[:, 0]) ** 2 + (rel_y - t * unit[:, 1]) ** 2
    nearest = distance.argmin(axis=1)
    rows = np.arange(len(world))
    d = np.sqrt(distance[rows, nearest])
    arc = along[nearest] + t[rows, nearest]
    texture = 0.9 + 0.12 * np.sign(np.sin(world[:, 0] * 0.9) * np.sin(world[:, 1] * 0.9))
    colors = appearance.grass * texture[:, None]
    colors = np.where((d < ROAD_HALF_WIDTH + KERB_WIDTH)[:, None], appearance.kerb, colors)
    colors = np.where((d < ROAD_HALF_WIDTH)[:, None], appearance.asphalt, colors)
    edge = np.abs(d - ROAD_HALF_WIDTH + 0.2) < 0.15
    dashes = (d < 0.18) & (np.mod(arc, 6.0) < 3.0)
    colors = np.where((edge | dashes)[:, None], 0.92, colors)
    haze = np.clip(local[:, 1:] / FAR, 0.0, 1.0) ** 1.5
    return colors * (1 - haze) + appearance.sky * 0.85 * haze


def point_segment_distance(
    points: np.ndarray, start: np.ndarray, unit: np.ndarray, length: np.ndarray
) -> np.ndarray:
    """Distances ``(p, s)`` from points ``(p, 2)`` to segments given by start, unit direction and length."""
    relative = points[:, None, :] - start[None]
    t = np.clip((relative * unit[None]).sum(-1), 0.0, length[None])
    return np.sqrt(((relative - t[..., None] * unit[None]) ** 2).sum(-1))


def sprite_parts(
    camera: Camera, sprite: Sprite
) -> list[tuple[tuple[float, float], tuple[float, float], np.ndarray]]:
    """The upright rectangles the camera sees of ``sprite``, back to front: ``((top, bottom), (left,
    right), colour)`` in pixels (sub-pixel, not clipped to the image); none outside ``(1 m, FAR)``."""
    if not 1.0 < sprite.forward < FAR:
        return []
    cy, cx = camera.center
    scale = camera.focal / sprite.forward
    u = cx - sprite.lateral * scale
    parts = list(PARTS[sprite.kind])
    if sprite.kind == "traffic_light":
        red, green = (LAMP_OFF, GREEN_LAMP) if sprite.green else (RED_LAMP, LAMP_OFF)
        parts += [(0.75, 4.05, 4.8, red), (0.75, 3.1, 3.85, green)]
    rectangles = []
    for width, bottom, top, color in parts:
        if sprite.kind == "car" and color is None:
            width = sprite.width
        elif sprite.kind == "car":
            width = sprite.width * 0.8
        half = width * scale / 2
        v_top = cy + (CAMERA_HEIGHT - top) * scale
        v_bottom = cy + (CAMERA_HEIGHT - bottom) * scale
        rectangles.append(((v_top, v_bottom), (u - half, u + half), np.asarray(color or sprite.color)))
    return rectangles


def draw_sprite(image: np.ndarray, camera: Camera, sprite: Sprite) -> None:
    for rows, cols, color in sprite_parts(camera, sprite):
        paint(image, rows, cols, color)


def sprite_box(camera: Camera, sprite: Sprite) -> tuple[float, float, float, float] | None:
    """The box around what the camera sees of ``sprite``, clipped to the image: ``(top, bottom, left,
    right)`` in pixels (sub-pixel; row 0 is the top edge); None where none of it is in view."""
    rectangles = sprite_parts(camera, sprite)
    if not rectangles:
        return None
    top = max(min(rows[0] for rows, _, _ in rectangles), 0.0)
    bottom = min(max(rows[1] for rows, _, _ in rectangles), float(camera.height))
    left = max(min(cols[0] for _, cols, _ in rectangles), 0.0)
    right = min(max(cols[1] for _, cols, _ in rectangles), float(camera.width))
    if bottom <= top or right <= left:
        return None
    return top, bottom, left, right


def paint(image: np.ndarray, rows: tuple[float, float], cols: tuple[float, float], color: np.ndarray) -> None:
    """Blend ``color`` into a sub-pixel rectangle, each pixel weighted by the area the rectangle covers."""
    row_weights, row_slice = coverage(*rows, image.shape[0])
    col_weights, col_slice = coverage(*cols, image.shape[1])
    if row_weights.size == 0 or col_weights.size == 0:
        return
    alpha = (row_weights[:, None] * col_weights[None, :])[..., None]
    patch = image[row_slice, col_slice]
    patch *= 1 - alpha
    patch += alpha * color


def coverage(low: float, high: float, size: int) -> tuple[np.ndarray, slice]:
    first, last = max(int(np.floor(low)), 0), min(int(np.ceil(high)), size)
    if last <= first:
        return np.zeros(0), slice(0, 0)
    cells = np.arange(first, last)
    return np.clip(np.minimum(high, cells + 1) - np.maximum(low, cells), 0.0, 1.0), slice(first, last)
