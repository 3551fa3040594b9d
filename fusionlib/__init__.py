"""fusionlib: multimodal fusion layers for PyTorch behind one interface.

>>> import torch, fusionlib as fl
>>> fusion = fl.create("block", input_dims=(26, 256), output_dim=7, mm_dim=256, chunks=5, rank=5)
>>> fusion(torch.randn(26), torch.randn(256)).shape
torch.Size([7])
"""

from . import functional, fusions, layers, options, tokens
from ._base import Fusion
from ._registry import (
    create,
    get_fusion_class,
    list_fusions,
    options_for,
    register,
    registered_classes,
    registered_name,
    unregister,
)
from .analytics import count_parameters
from .fusions import *  # noqa: F403 (the built-in fusions, exported statically there, by class name)
from .tokens import (
    BAN,
    AttentionPool,
    BilinearAttention,
    CoAttention,
    CrossAttention,
    MulT,
    SelfAttentionPool,
)

__version__ = "0.2.0.dev0"

__all__ = [
    *fusions.__all__,
    "BAN",
    "AttentionPool",
    "BilinearAttention",
    "CoAttention",
    "CrossAttention",
    "Fusion",
    "MulT",
    "SelfAttentionPool",
    "__version__",
    "count_parameters",
    "create",
    "functional",
    "get_fusion_class",
    "layers",
    "list_fusions",
    "options",
    "options_for",
    "register",
    "registered_classes",
    "registered_name",
    "tokens",
    "unregister",
]
