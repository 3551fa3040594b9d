"""Named benchmark settings: input dims, output dim and each fusion's hyperparameters.

- ``beef``: (26, 256) → 7, the BEEF explanation module (BLOCK with ``mm_dim`` 256, 5 chunks of rank 5,
  normalised after the concatenation, as ``options/hdd_beef.yaml``).
- ``vqa``: (2400, 2048) → 3000, the BLOCK paper's VQA scale (BLOCK with ``mm_dim`` 1600, 18 chunks of
  rank 15, as its VQA 2.0 configuration); the other fusions at block.bootstrap.pytorch's defaults,
  except Tucker (``mm_dim`` 256: the default 1600 is a 4.1-billion-parameter core) and Bilinear, whose
  full (2400 x 2048 x 3000) core of 14.7 billion parameters cannot be built.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Preset:
    name: str
    input_dims: tuple[int, ...]
    output_dim: int
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    unsupported: dict[str, str] = field(default_factory=dict)
    """Fusions that cannot run at this setting, with the reason."""

    def hyperparameters(self, fusion: str) -> dict[str, Any]:
        return dict(self.settings.get(fusion, {}))


PRESETS = {
    "beef": Preset(
        "beef",
        (26, 256),
        7,
        {
            "bilinear": {},
            "block": {"mm_dim": 256, "chunks": 5, "rank": 5, "pos_norm": "after_cat"},
            "block_tucker": {"mm_dim": 256, "chunks": 5},
            "mutan": {"mm_dim": 256, "rank": 5},
            "tucker": {"mm_dim": 256},
            "mlb": {"mm_dim": 256},
            "mfb": {"mm_dim": 256, "factor": 5},
            "mfh": {"mm_dim": 256, "factor": 5},
            "mcb": {"mm_dim": 1024},
            "linear_sum": {"mm_dim": 256},
            "cat_mlp": {"dimensions": (256, 256)},
        },
    ),
    "vqa": Preset(
        "vqa",
        (2400, 2048),
        3000,
        {
            "block": {"mm_dim": 1600, "chunks": 18, "rank": 15},
            "block_tucker": {"mm_dim": 1600, "chunks": 20},
            "mutan": {"mm_dim": 1600, "rank": 15},
            "tucker": {"mm_dim": 256},
            "mlb": {"mm_dim": 1200},
            "mfb": {"mm_dim": 1200, "factor": 2},
            "mfh": {"mm_dim": 1200, "factor": 2},
            "mcb": {"mm_dim": 16000},
            "linear_sum": {"mm_dim": 1200},
            "cat_mlp": {"dimensions": (500, 500)},
        },
        unsupported={"bilinear": "a full 2400 x 2048 x 3000 core has 14.7 billion parameters"},
    ),
}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
