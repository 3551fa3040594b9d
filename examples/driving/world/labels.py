"""The label vocabularies of the driving world: HDD's cause classes and blinker states."""

from __future__ import annotations

CAUSES = (
    "background",
    "congestion",
    "stop sign",
    "red light",
    "crossing vehicle",
    "parked vehicle",
    "crossing pedestrian",
)
"""Cause classes in HDD's order (class 0 is background); the metrics average the six others."""

BACKGROUND, CONGESTION, STOP_SIGN, RED_LIGHT, CROSSING_VEHICLE, PARKED_VEHICLE, CROSSING_PEDESTRIAN = range(7)

BLINKERS = ("none", "left", "right")
"""Blinker states, coded as HDD's 0 = none, 1 = left turn, 2 = right turn."""

NO_BLINKER, LEFT_BLINKER, RIGHT_BLINKER = range(3)

CAR_COLOR_NAMES = ("white", "black", "blue", "yellow", "green", "grey")
"""The names of the cars' paints, in the order of `.timeline.CAR_COLORS`."""

SIDES = ("left", "right")
"""Where a crossing road user comes from, as the ego sees it."""

NO_DETAIL = -1
"""A frame's subject colour or side when its cause has no subject, or the subject none of them."""
