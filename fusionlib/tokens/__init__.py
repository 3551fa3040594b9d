"""Token-level fusion: modules that fuse or pool *sets* of tokens, with masks on both sides.

Each module is one file; what they share lives once: the masks and the masked softmax (`_masks`), the
input checks (`_checks`), the config and repr (`_module`). Masks are True for a real token.
"""

from __future__ import annotations

from ._masks import lengths_mask, masked_softmax
from ._module import TokenModule, from_config
from .attention_pool import AttentionPool
from .ban import BAN
from .bilinear_attention import BilinearAttention
from .co_attention import CoAttention
from .cross_attention import CrossAttention
from .mult import MulT
from .self_attention_pool import SelfAttentionPool

__all__ = [
    "BAN",
    "AttentionPool",
    "BilinearAttention",
    "CoAttention",
    "CrossAttention",
    "MulT",
    "SelfAttentionPool",
    "TokenModule",
    "from_config",
    "lengths_mask",
    "masked_softmax",
]
