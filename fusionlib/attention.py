"""The former home of `AttentionPool` and `masked_softmax`, now in `fusionlib.tokens`; kept so that
``from fusionlib.attention import AttentionPool`` goes on working."""

from __future__ import annotations

from .tokens import AttentionPool, masked_softmax

__all__ = ["AttentionPool", "masked_softmax"]
