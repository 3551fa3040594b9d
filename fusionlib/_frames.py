"""A method inherited by many classes, given a code object of each class's own.

``torch.compile`` keeps its compiled variants of a Python frame on the frame's code object, at most
``torch._dynamo.config.recompile_limit`` (8) of them, and runs the frame eagerly past that. A method
that every fusion (or token module) inherits has one code object for all of them, so the ninth class
compiled in a process would silently run uncompiled. A copy of the method per class, the same code under
a code object of its own, gives each class its own variants, as a method written in the class would.
"""

from __future__ import annotations

import functools
import types
from typing import Any

__all__ = ["own_method"]


def own_method(cls: type, name: str) -> None:
    """Give ``cls`` its own copy of the method ``name`` it inherits (nothing where it defines one)."""
    if name in cls.__dict__:
        return
    inherited: Any = getattr(cls, name)
    function = getattr(inherited, "__func__", inherited)
    if not isinstance(function, types.FunctionType):
        return
    code = function.__code__.replace(co_qualname=f"{cls.__qualname__}.{name}")
    copy = types.FunctionType(
        code, function.__globals__, function.__name__, function.__defaults__, function.__closure__
    )
    copy.__kwdefaults__ = function.__kwdefaults__
    functools.update_wrapper(copy, function)
    copy.__qualname__ = f"{cls.__qualname__}.{name}"
    setattr(cls, name, copy)
