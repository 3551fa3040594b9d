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
