"""Small configurations of every built-in fusion, for the generic tests."""

from __future__ import annotations

from typing import Any

# Small but non-trivial: uneven chunks, rank > 1, normalisations and dropouts on.
SMALL: dict[str, dict[str, Any]] = {
    "bilinear": {"input_dims": (6, 9), "output_dim": 5, "dropout_input": 0.1},
    "block": {
        "input_dims": (6, 9),
        "output_dim": 5,
        "mm_dim": 22,
        "chunks": 4,
        "rank": 3,
        "dropout_pre_lin": 0.1,
    },
    "block_tucker": {
        "input_dims": (6, 9),
        "output_dim": 5,
        "mm_dim": 14,
        "chunks": 3,
        "pos_norm": "after_cat",
    },
    "cat_mlp": {"input_dims": (6, 9), "output_dim": 5, "dimensions": (12, 7), "dropout": 0.1},
    "linear_sum": {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 16, "normalize": True},
    "mcb": {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 32, "normalize": True},
    "mfb": {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 8, "factor": 3, "dropout_pre_norm": 0.1},
    "mfh": {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 8, "factor": 2, "normalize": True},
    "mlb": {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 16, "activ_input": "tanh"},
    "mutan": {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 12, "rank": 3, "normalize": True},
    "tucker": {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 7, "dropout_input": 0.1},
}

BINARY = {"bilinear", "block_tucker", "tucker"}
SHAREABLE = {"block", "block_tucker", "mutan", "tucker"}


def three_inputs(name: str) -> dict[str, Any]:
    """The small config of an n-ary fusion with a third input."""
    config = {**SMALL[name], "input_dims": (6, 9, 4)}
    if name == "mfh":
        # Three ReLU'd factors of 16 features leave MFH's second stage with at most one live feature
        # per row, whose normalised value is constant: its weights' true gradient is exactly 0.
        config["activ_input"] = "tanh"
    return config


def shared(name: str) -> dict[str, Any]:
    """The small config with equal input dims and ``shared=True``."""
    return {**SMALL[name], "input_dims": (8, 8), "shared": True}
