"""Loaders for users who own the real datasets: HDD (causes) and BDD-X (captions).

Neither can be downloaded here; both are read from the layouts their releases use, as the official BEEF
code reads them. See docs/driving.md for the layouts and the official splits.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["SOURCES", "add_data_options"]

SOURCES = ("synthetic", "hdd", "bddx")


def add_data_options(group: argparse._ArgumentGroup, text: str) -> None:
    """``--data`` and ``--data-dir``, shared by every command; ``text`` says which sources it reads."""
    group.add_argument("--data", default="synthetic", choices=SOURCES, help=text)
    group.add_argument("--data-dir", type=Path, help="folder holding the dataset named by --data")
