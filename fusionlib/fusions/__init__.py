"""The fusions; importing this package registers every one of them."""

from .bilinear import Bilinear
from .block import Block, BlockTucker
from .cat_mlp import ConcatMLP
from .mcb import MCB
from .mfb import MFB, MFH
from .mlb import MLB, LinearSum
from .mutan import Mutan, Tucker

__all__ = [
    "MCB",
    "MFB",
    "MFH",
    "MLB",
    "Bilinear",
    "Block",
    "BlockTucker",
    "ConcatMLP",
    "LinearSum",
    "Mutan",
    "Tucker",
]
