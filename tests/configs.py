"""The small configuration of every registered fusion, from the fusions themselves (``small_config``)."""

from __future__ import annotations

from typing import Any

import fusionlib as fl

SMALL: dict[str, dict[str, Any]] = {
    name: dict(fl.get_fusion_class(name).small_config) for name in fl.list_fusions()
}
BINARY = {name for name in SMALL if fl.get_fusion_class(name).max_inputs == 2}
SHAREABLE = {name for name in SMALL if "shared" in fl.get_fusion_class(name).options}


def three_inputs(name: str) -> dict[str, Any]:
    """The small config of an n-ary fusion with a third input."""
    return {**SMALL[name], "input_dims": (*SMALL[name]["input_dims"], 4)}


def shared(name: str) -> dict[str, Any]:
    """The small config with equal input dims and ``shared=True``."""
    return {**SMALL[name], "input_dims": (8, 8), "shared": True}
