"""Named benchmark settings: input dims and output dim; each fusion's hyperparameters come from its class.

- ``beef``: (26, 256) → 7, the BEEF explanation module (BLOCK with ``mm_dim`` 256, 5 chunks of rank 5,
  normalised after the concatenation, as ``options/hdd_beef.yaml``).
- ``vqa``: (2400, 2048) → 3000, the BLOCK paper's VQA scale (BLOCK with ``mm_dim`` 1600, 18 chunks of
  rank 15, as its VQA 2.0 configuration); the other fusions at block.bootstrap.pytorch's defaults,
  except Tucker (``mm_dim`` 256: the default 1600 is a 4.1-billion-parameter core) and Bilinear, whose
  full (2400 x 2048 x 3000) core of 14.7 billion parameters cannot be built.

A fusion states its settings for each preset in its ``benchmark_settings`` (`fusionlib.Fusion`); one that
states none runs with its defaults. A fusion whose output size its inputs fix (FiLM) runs with that size
(`Preset.output_dim_for`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .. import get_fusion_class, list_fusions

__all__ = ["PRESETS", "Preset", "get_preset"]


@dataclass(frozen=True)
class Preset:
    """A benchmark geometry, and each registered fusion's hyperparameters there."""

    name: str
    input_dims: tuple[int, ...]
    output_dim: int

    def output_dim_for(self, fusion: str) -> int:
        """The output size ``fusion`` runs with here: the preset's, unless the fusion's math fixes it
        from its inputs (FiLM's is its first input's: the features it modulates)."""
        required = get_fusion_class(fusion).required_output_dim(self.input_dims)
        return self.output_dim if required is None else required

    def hyperparameters(self, fusion: str) -> dict[str, Any]:
        """The hyperparameters ``fusion`` (a registry name) runs with at this preset (a copy)."""
        setting = get_fusion_class(fusion).benchmark_settings.get(self.name, {})
        return dict(setting) if isinstance(setting, dict) else {}

    @property
    def settings(self) -> dict[str, dict[str, Any]]:
        """Every registered fusion that runs at this preset, with its hyperparameters."""
        return {name: self.hyperparameters(name) for name in list_fusions() if name not in self.unsupported}

    @property
    def unsupported(self) -> dict[str, str]:
        """The registered fusions that cannot run at this preset, with the reason."""
        reasons = {name: get_fusion_class(name).benchmark_settings.get(self.name) for name in list_fusions()}
        return {name: reason for name, reason in reasons.items() if isinstance(reason, str)}


PRESETS = {
    "beef": Preset("beef", (26, 256), 7),
    "vqa": Preset("vqa", (2400, 2048), 3000),
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``; ``ValueError`` listing the presets otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
