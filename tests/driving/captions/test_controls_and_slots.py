"""The driver's control signals against closed forms, and the attended slots of a segment."""

from __future__ import annotations

import numpy as np
import pytest

from examples.driving.captions.controls import (
    ControlStatistics,
    course_change,
    drive_controls,
    goal_direction,
)
from examples.driving.captions.data import SLOTS, attended_slots


def test_course_change_is_the_heading_minus_its_backward_smoothing():
    rng = np.random.default_rng(0)
    headings = np.cumsum(rng.normal(0, 0.05, 40))
    fps = 3.0
    alpha = 1 - 0.99 ** (10 / fps)
    course = np.degrees(headings)
    # The backward smoothing in closed form: weights alpha (1 - alpha)^k on the k-th next frame, the
    # last frame taking the remaining weight.
    n = len(course)
    expected = np.empty(n)
    for t in range(n):
        k = np.arange(n - 1 - t)
        smoothed = (alpha * (1 - alpha) ** k * course[t + k]).sum() + (1 - alpha) ** (n - 1 - t) * course[-1]
        expected[t] = course[t] - smoothed
    np.testing.assert_allclose(course_change(headings, fps), expected, rtol=1e-5, atol=1e-4)
    # A straight road has no course change; a left turn coming up shows before it, with a negative sign
    # (the smoothed course is already to the left).
    assert np.allclose(course_change(np.zeros(10), fps), 0)
    turn = course_change(np.concatenate([np.zeros(20), np.full(20, np.pi / 2)]), fps)
    assert turn[15] < -10


def test_goal_direction_is_the_signed_angle_to_the_last_position():
    positions = np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 5.0], [0.0, 10.0]])
    headings = np.array([0.0, np.pi / 2, np.pi, 0.0])
    np.testing.assert_allclose(goal_direction(positions, headings), [90.0, 0.0, -45.0, 0.0], atol=1e-4)


def test_controls_per_drive_and_their_standardisation():
    speeds = np.array([0.0, 3.0, 6.0, 10.0, 10.0, 4.0], np.float32)
    headings = np.zeros(6, np.float32)
    positions = np.stack([np.arange(6.0), np.zeros(6)], axis=1).astype(np.float32)
    drive = np.array([0, 0, 0, 1, 1, 1])
    controls = drive_controls(speeds, headings, positions, drive, fps=2.0)
    # np.gradient per drive (not across the boundary), times the frame rate.
    np.testing.assert_allclose(controls.acceleration, [6.0, 6.0, 6.0, 0.0, -6.0, -12.0])
    assert controls.targets().shape == (6, 2)
    assert controls.inputs().tolist()[0] == [0.0, 0.0]
    stats = ControlStatistics.of(controls)
    standard = stats.standardise(controls.targets())
    np.testing.assert_allclose(standard.mean(0), 0, atol=1e-6)
    np.testing.assert_allclose(stats.restore(standard), controls.targets(), atol=1e-5)


def test_long_segments_attend_twenty_equally_spaced_frames():
    slots, mask = attended_slots(100, 140, first=0, end=400, fps=3.0)
    frames = np.arange(97, 143)  # one second before and after
    np.testing.assert_array_equal(slots, frames[(np.arange(SLOTS) * len(frames)) // SLOTS])
    assert (mask == 1).all()


def test_short_segments_are_left_padded_and_masked():
    slots, mask = attended_slots(10, 16, first=8, end=17, fps=3.0)
    frames = np.arange(8, 17)  # clipped to the drive
    assert mask.tolist() == [0.0] * (SLOTS - len(frames)) + [1.0] * len(frames)
    np.testing.assert_array_equal(slots[-len(frames) :], frames)
    assert (slots[: SLOTS - len(frames)] == frames[0]).all()


@pytest.mark.parametrize("length", [1, 19, 20, 21])
def test_slots_never_leave_the_segment_window(length):
    slots, mask = attended_slots(50, 50 + length, first=0, end=1000, fps=3.0)
    assert slots.min() >= 47
    assert slots.max() < 53 + length
    assert int(mask.sum()) == min(SLOTS, length + 6)
