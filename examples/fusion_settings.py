"""Hyperparameters of each fusion at the BEEF explanation module's scale: (26, d) → 7 classes.

BLOCK's are the paper's (``mm_dim`` 256, 5 chunks of rank 5, normalisation after the concatenation);
the others are sized to a comparable budget. A fusion registered by a user and missing here is built
with its own defaults.
"""

from __future__ import annotations

from typing import Any

SETTINGS: dict[str, dict[str, Any]] = {
    "bilinear": {},
    "block": {"mm_dim": 256, "chunks": 5, "rank": 5, "pos_norm": "after_cat"},
    "block_tucker": {"mm_dim": 256, "chunks": 5},
    "mutan": {"mm_dim": 256, "rank": 5},
    "tucker": {"mm_dim": 64},
    "mlb": {"mm_dim": 256},
    "mfb": {"mm_dim": 256, "factor": 5},
    "mfh": {"mm_dim": 256, "factor": 5},
    "mcb": {"mm_dim": 1024},
    "linear_sum": {"mm_dim": 256},
    "cat_mlp": {"dimensions": (256, 256)},
}


def settings_for(name: str) -> dict[str, Any]:
    """The hyperparameters above for ``name`` (a copy), or none for a fusion not listed."""
    return dict(SETTINGS.get(name, {}))
