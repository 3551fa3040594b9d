"""fusionlib: multimodal fusion layers for PyTorch behind one interface.

>>> import torch, fusionlib as fl
>>> fusion = fl.create("block", input_dims=(26, 256), output_dim=7, mm_dim=256, chunks=5, rank=5)
>>> fusion(torch.randn(26), torch.randn(256)).shape
torch.Size([7])
"""

from . import functional
from ._base import Fusion
from ._registry import create, get_fusion_class, list_fusions, register, unregister
from .analytics import count_parameters
from .fusions import (
    MCB,
    MFB,
    MFH,
    MLB,
    Bilinear,
    Block,
    BlockTucker,
    ConcatMLP,
    LinearSum,
    Mutan,
    Tucker,
)

__version__ = "0.1.0"

__all__ = [
    "MCB",
    "MFB",
    "MFH",
    "MLB",
    "Bilinear",
    "Block",
    "BlockTucker",
    "ConcatMLP",
    "Fusion",
    "LinearSum",
    "Mutan",
    "Tucker",
    "__version__",
    "count_parameters",
    "create",
    "functional",
    "get_fusion_class",
    "list_fusions",
    "register",
    "unregister",
]
