"""A testing kit for fusions: the generic contract and hypothesis strategies.

``assert_fusion_contract(factory)`` runs the checks that every fusion must pass (shapes and
broadcasting, input errors, dtypes, factory kwargs, meta device, repr, pickle, gradients, compile);
``assert_token_contract(module, spec)`` those of a token module (masks, padding, empty rows, maps).
The strategies (``fusion_configs``, ``fusion_inputs``, ..., and ``token_batches`` for token sets with their
masks) need the ``test`` extra (hypothesis).
"""

from __future__ import annotations

from typing import Any

from ._inputs import make_inputs
from .contract import assert_fusion_contract
from .token_contract import TokenSpec, assert_token_contract

# The strategies import hypothesis, a test dependency: they load only when asked for (__getattr__).
_STRATEGIES = (
    "broadcastable_shapes",
    "fusion_configs",
    "fusion_hyperparameters",
    "fusion_inputs",
    "fusions",
    "input_dims",
)
_TOKEN_STRATEGIES = ("TokenBatch", "mask_forms", "token_batches")

__all__ = [
    "TokenSpec",
    "assert_fusion_contract",
    "assert_token_contract",
    "make_inputs",
    *_STRATEGIES,
    *_TOKEN_STRATEGIES,
]


def __getattr__(name: str) -> Any:
    if name in _STRATEGIES or name in _TOKEN_STRATEGIES:
        try:
            from . import strategies, token_strategies
        except ModuleNotFoundError as error:  # pragma: no cover - depends on the environment
            raise ModuleNotFoundError(
                f"fusionlib.testing.{name} needs hypothesis: pip install 'torch-fusionlib[test]'"
            ) from error
        return getattr(strategies if name in _STRATEGIES else token_strategies, name)
    raise AttributeError(f"module 'fusionlib.testing' has no attribute {name!r}")
