"""fusionlib: multimodal fusion layers for PyTorch behind one interface.

>>> import torch, fusionlib as fl
>>> fusion = fl.create("block", input_dims=(26, 256), output_dim=7, mm_dim=256, chunks=5, rank=5)
>>> fusion(torch.randn(26), torch.randn(256)).shape
torch.Size([7])
"""

from . import functional, layers, options
from ._base import Fusion
from ._registry import (
    create,
    get_fusion_class,
    list_fusions,
    register,
    registered_classes,
    registered_name,
    unregister,
)
from .analytics import count_parameters
from .attention import AttentionPool
from .fusions import *  # noqa: F403 (the registered built-in fusions, by class name)
from .fusions import __all__ as _fusions

__version__ = "0.1.0"


def __getattr__(name: str) -> type[Fusion]:
    # The fusions above are found by discovery, which type checkers cannot follow: this tells them
    # that fusionlib.<Name> is a fusion class. At run time every built-in is already an attribute.
    raise AttributeError(f"module 'fusionlib' has no attribute {name!r}")


__all__ = [
    *_fusions,
    "AttentionPool",
    "Fusion",
    "__version__",
    "count_parameters",
    "create",
    "functional",
    "get_fusion_class",
    "layers",
    "list_fusions",
    "options",
    "register",
    "registered_classes",
    "registered_name",
    "unregister",
]
