"""The built-in fusions, one module each; importing a module registers its fusions.

The classes are exported by name, statically, so that type checkers and editors see each one and its
constructor (``tests/test_declaration.py`` checks that these are exactly the registered built-ins).
``Block`` and ``Mutan`` are the former names of `BLOCK` and `MUTAN`: class names follow the methods'
papers (capitals where the paper writes them: BLOCK, MUTAN, MLB, FiLM), descriptive ones are CapWords.
"""

from .attention_sum import AttentionSum
from .bilinear import Bilinear
from .block import BLOCK, Block, BlockTucker
from .cat_mlp import ConcatMLP
from .deepset import Deepset
from .film import FiLM
from .gmu import GMU
from .lmf import LMF
from .mcb import MCB
from .mfb import MFB, MFH
from .mlb import MLB, LinearSum
from .mutan import MUTAN, Mutan, Tucker
from .tfn import TFN

ALIASES = {"Block": "BLOCK", "Mutan": "MUTAN"}
"""Former class names, still exported: alias -> the class's name."""

__all__ = [
    "BLOCK",
    "GMU",
    "LMF",
    "MCB",
    "MFB",
    "MFH",
    "MLB",
    "MUTAN",
    "TFN",
    "AttentionSum",
    "Bilinear",
    "Block",
    "BlockTucker",
    "ConcatMLP",
    "Deepset",
    "FiLM",
    "LinearSum",
    "Mutan",
    "Tucker",
]
