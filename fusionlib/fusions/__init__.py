"""The fusions: every module of this package is imported, which registers its fusions.

A new fusion is one module here (and its documentation page): nothing else lists the fusions. The
registered classes are the names this package exports, and ``fusionlib`` re-exports them.
"""

import importlib
import pkgutil

from .._registry import registered_classes

for _module in pkgutil.iter_modules(__path__):
    if not _module.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_module.name}")

_BUILT_IN = {cls.__name__: cls for cls in registered_classes() if cls.__module__.startswith(f"{__name__}.")}
globals().update(_BUILT_IN)
__all__ = sorted(_BUILT_IN)
