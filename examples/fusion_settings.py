"""Hyperparameters of each fusion at the BEEF explanation module's scale: (26, d) → 7 classes.

BLOCK's are the paper's (``mm_dim`` 256, 5 chunks of rank 5, normalisation after the concatenation);
the others are sized to a comparable budget. A fusion registered by a user and missing here is built
with its own defaults.
"""

from __future__ import annotations

from typing import Any

from fusionlib.bench import PRESETS

# fusionlib.bench's "beef" preset, with a 64-wide Tucker core (its 256-wide one has 16.8 M weights).
SETTINGS: dict[str, dict[str, Any]] = {**PRESETS["beef"].settings, "tucker": {"mm_dim": 64}}


def settings_for(name: str) -> dict[str, Any]:
    """The hyperparameters above for ``name`` (a copy), or none for a fusion not listed."""
    return dict(SETTINGS.get(name, {}))
