"""Route geometry: the centre line of the road the ego follows, and the roads that cross it.

The route is straight except for 90° circular turns; it is sampled every ``STEP`` metres of arc length,
with heading ``theta`` (radians, counter-clockwise from the world's x axis). Route coordinates
``(s, offset)`` map to the world as ``P(s) + offset · N(s)``, ``N`` the left normal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .labels import LEFT_BLINKER
from .timeline import TURN_RADIUS

STEP = 0.25
CROSS_ROAD_REACH = 45.0


@dataclass(frozen=True)
class Route:
    """Route samples: arc length ``s``, world position ``xy`` and heading ``theta`` at each."""

    s: np.ndarray
    xy: np.ndarray
    theta: np.ndarray

    def pose(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World position (…, 2) and heading (…) of the centre line at arc length ``s``."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.s[-1])
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        return np.stack([x, y], axis=-1), np.interp(s, self.s, self.theta)

    def to_world(self, s: np.ndarray | float, offset: np.ndarray | float) -> np.ndarray:
        """World position of route coordinates ``(s, offset)``."""
        position, theta = self.pose(s)
        normal = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
        return position + np.asarray(offset)[..., None] * normal


def build_route(length: float, turns: list[tuple[float, int]]) -> Route:
    """Integrate the curvature: ``±1/TURN_RADIUS`` over each quarter-circle turn, 0 elsewhere."""
    s = np.arange(0.0, length + STEP, STEP)
    curvature = np.zeros_like(s)
    for start, direction in turns:
        inside = (s >= start) & (s < start + np.pi / 2 * TURN_RADIUS)
        curvature[inside] = (1.0 if direction == LEFT_BLINKER else -1.0) / TURN_RADIUS
    theta = np.concatenate([[np.pi / 2], np.pi / 2 + np.cumsum(curvature[:-1] * STEP)])
    steps = np.stack([np.cos(theta[:-1]), np.sin(theta[:-1])], axis=-1) * STEP
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    return Route(s, xy, theta)


def road_segments(
    route: Route, crossings: list[float], turns: list[tuple[float, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """Centre lines of all roads as segments ``(n, 2, 2)`` and the arc length at each segment's start.

    Straight stretches of the route are one segment each and turns are cut into 1.5 m pieces; each
    crossing adds a road across the route's incoming direction and the straight road on through the
    intersection (for a turn, the arm the ego does not take).
    """
    fine = np.arange(0.0, route.s[-1], 1.5)
    _, theta = route.pose(fine)
    bends = np.abs(np.diff(theta, prepend=theta[0], append=theta[-1])) > 1e-9
    vertices = fine[bends[:-1] | bends[1:] | (np.arange(len(fine)) % 40 == 0)]
    vertices = np.unique(np.concatenate([vertices, fine[[0, -1]]]))
    points, _ = route.pose(vertices)
    segments = [np.stack([points[:-1], points[1:]], axis=1)]
    along = [vertices[:-1]]
    turn_starts = {round(start + TURN_RADIUS, 3): start for start, _ in turns}
    for crossing in crossings:
        start = turn_starts.get(round(crossing, 3))
        if start is None:
            corner, theta = route.pose(crossing)
        else:
            entry, theta = route.pose(start)
            corner = entry + TURN_RADIUS * np.array([np.cos(theta), np.sin(theta)])
        tangent = np.array([np.cos(theta), np.sin(theta)])
        normal = np.array([-tangent[1], tangent[0]])
        segments.append(
            np.stack([corner - CROSS_ROAD_REACH * normal, corner + CROSS_ROAD_REACH * normal])[None]
        )
        segments.append(
            np.stack([corner - CROSS_ROAD_REACH * tangent, corner + CROSS_ROAD_REACH * tangent])[None]
        )
        along += [np.zeros(1), np.zeros(1)]
    return np.concatenate(segments), np.concatenate(along)
