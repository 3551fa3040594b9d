"""The plain formulation a fusion is timed against: each fusion's own `fusionlib.Fusion.plain_formulation`."""

from __future__ import annotations

from torch import nn

from .. import Fusion

__all__ = ["reference_for"]


def reference_for(fusion: nn.Module) -> nn.Module | None:
    """The plain formulation of ``fusion`` with the same weights, in the same mode, or ``None``."""
    if not isinstance(fusion, Fusion):
        return None
    plain = fusion.plain_formulation()
    return None if plain is None else plain.train(fusion.training)
