"""The end-to-end driver's targets and inputs per frame, as the official BDD-X code derives them from logs.

- *acceleration*: the gradient of the speed, m/s² (the official "accelerator": ``np.gradient`` of the GPS
  speed);
- *course change*: the heading in degrees minus its exponential smoothing run backwards in time, so a
  turn coming up shows before the heading moves (the official code: ``alpha = 0.01`` at 10 Hz, rescaled
  here to the same time constant at the world's frame rate); positive to the left;
- *speed* (m/s) and *goal direction* (the signed angle in degrees from the heading to the drive's final
  position): the two scalar inputs the official driver appends to its video feature.

The targets are standardised with the training split's statistics, as the official code does with its
fixed train statistics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ControlStatistics", "Controls", "course_change", "drive_controls", "goal_direction"]

OFFICIAL_ALPHA = 0.01
OFFICIAL_FPS = 10.0


def course_change(headings: np.ndarray, fps: float) -> np.ndarray:
    """Heading (degrees) minus its backward exponential smoothing, at the official time constant."""
    course = np.degrees(headings.astype(np.float64))
    alpha = 1.0 - (1.0 - OFFICIAL_ALPHA) ** (OFFICIAL_FPS / fps)
    smoothed = np.empty_like(course)
    smoothed[-1] = course[-1]
    for index in range(len(course) - 2, -1, -1):
        smoothed[index] = alpha * course[index] + (1.0 - alpha) * smoothed[index + 1]
    return (course - smoothed).astype(np.float32)


def goal_direction(positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """Signed angle (degrees, left positive) from each heading to the direction of the last position."""
    to_goal = positions[-1][None] - positions
    bearing = np.arctan2(to_goal[:, 1], to_goal[:, 0])
    angle = np.angle(np.exp(1j * (bearing - headings.astype(np.float64))))
    angle[np.linalg.norm(to_goal, axis=1) < 1.0] = 0.0  # at the goal, no direction
    return np.degrees(angle).astype(np.float32)


@dataclass(frozen=True)
class Controls:
    """Per-frame control signals of a split, frames concatenated as in `..dataset.DrivingData`."""

    acceleration: np.ndarray
    course: np.ndarray
    speed: np.ndarray
    goal: np.ndarray

    def targets(self) -> np.ndarray:
        """``(n, 2)``: course change, then acceleration (the official output columns)."""
        return np.stack([self.course, self.acceleration], axis=1)

    def inputs(self) -> np.ndarray:
        """``(n, 2)``: speed and goal direction, raw, as the official driver takes them."""
        return np.stack([self.speed, self.goal], axis=1)


@dataclass(frozen=True)
class ControlStatistics:
    """Mean and standard deviation of the targets on the training split."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def of(cls, controls: Controls) -> ControlStatistics:
        targets = controls.targets().astype(np.float64)
        return cls(targets.mean(0).astype(np.float32), np.maximum(targets.std(0), 1e-6).astype(np.float32))

    def standardise(self, targets: np.ndarray) -> np.ndarray:
        return ((targets - self.mean) / self.std).astype(np.float32)

    def restore(self, standardised: np.ndarray) -> np.ndarray:
        return (standardised * self.std + self.mean).astype(np.float32)


def drive_controls(
    speeds: np.ndarray, headings: np.ndarray, positions: np.ndarray, drive_index: np.ndarray, fps: float
) -> Controls:
    """The control signals of every frame, computed drive by drive."""
    parts: dict[str, list[np.ndarray]] = {"acceleration": [], "course": [], "speed": [], "goal": []}
    for drive in np.unique(drive_index):
        rows = np.flatnonzero(drive_index == drive)
        speed = speeds[rows].astype(np.float64)
        parts["acceleration"].append((np.gradient(speed) * fps).astype(np.float32))
        parts["course"].append(course_change(headings[rows], fps))
        parts["speed"].append(speeds[rows].astype(np.float32))
        parts["goal"].append(goal_direction(positions[rows], headings[rows]))
    return Controls(**{name: np.concatenate(values) for name, values in parts.items()})
