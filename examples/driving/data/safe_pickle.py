"""Unpickling a dataset's file with an allow-list: a pickle can name any callable, and loading runs it.

HDD ships its annotation index as a pickled dict holding a pandas DataFrame. A plain ``pickle.load``
of a crafted file executes arbitrary code, so only the classes and reconstructors that pandas and numpy
DataFrames pickle to (across pandas 1.x-3.x and numpy 1.x-2.x) may be named; anything else is refused
with its name.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

from .errors import DatasetError

__all__ = ["ALLOWED", "load_restricted_pickle"]

_NUMPY_CORE = ("numpy.core.multiarray", "numpy._core.multiarray")
_NUMPY_NUMERIC = ("numpy.core.numeric", "numpy._core.numeric")

ALLOWED: frozenset[tuple[str, str]] = frozenset(
    [
        *((module, name) for module in ("builtins", "__builtin__") for name in ("slice", "set", "frozenset", "complex", "bytearray", "object")),
        ("_codecs", "encode"),  # how protocol 2 spells a bytes object
        ("copyreg", "_reconstructor"),  # rebuilds an instance of a class that must itself be allowed
        ("numpy", "dtype"),
        ("numpy", "ndarray"),
        *((module, name) for module in _NUMPY_CORE for name in ("_reconstruct", "scalar")),
        *((module, "_frombuffer") for module in _NUMPY_NUMERIC),
        ("pandas", "DataFrame"),
        ("pandas", "Series"),
        ("pandas", "Index"),
        ("pandas", "RangeIndex"),
        ("pandas", "StringDtype"),
        ("pandas", "CategoricalDtype"),
        ("pandas", "Categorical"),
        ("pandas.arrays", "StringArray"),
        ("pandas.core.frame", "DataFrame"),
        ("pandas.core.series", "Series"),
        ("pandas.core.indexes.base", "_new_Index"),
        ("pandas.core.indexes.base", "Index"),
        ("pandas.core.indexes.range", "RangeIndex"),
        ("pandas.core.indexes.numeric", "Int64Index"),
        ("pandas.core.indexes.numeric", "Float64Index"),
        ("pandas.core.internals.managers", "BlockManager"),
        ("pandas.core.internals.managers", "SingleBlockManager"),
        ("pandas.core.internals.blocks", "new_block"),
        ("pandas.core.internals.blocks", "Block"),
        ("pandas.core.internals.blocks", "ObjectBlock"),
        ("pandas.core.internals.blocks", "IntBlock"),
        ("pandas.core.internals.blocks", "FloatBlock"),
        ("pandas.core.internals.blocks", "NumpyBlock"),
        ("pandas._libs.internals", "_unpickle_block"),
        ("pandas._libs.arrays", "__pyx_unpickle_NDArrayBacked"),
        ("pandas.core.arrays.string_", "StringArray"),
        ("pandas.core.arrays.string_", "StringDtype"),
        ("pandas.core.arrays.categorical", "Categorical"),
        ("pandas.core.dtypes.dtypes", "CategoricalDtype"),
    ]
)  # fmt: skip


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, handle: Any, path: Path) -> None:
        super().__init__(handle)
        self.path = path

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in ALLOWED:
            raise DatasetError(
                self.path,
                f"refuses to unpickle {module}.{name}: this file may only hold pandas and numpy data "
                "(a pickle that names other callables can run code when loaded)",
            )
        return super().find_class(module, name)


def load_restricted_pickle(path: Path) -> Any:
    """The object pickled in ``path``, built only from `ALLOWED` classes; `DatasetError` otherwise."""
    try:
        with open(path, "rb") as handle:
            return _RestrictedUnpickler(handle, path).load()
    except DatasetError:
        raise
    except (pickle.UnpicklingError, EOFError, ModuleNotFoundError, AttributeError, ImportError) as error:
        raise DatasetError(path, f"unreadable pickle ({error})") from None
    except (TypeError, ValueError, IndexError, KeyError) as error:
        raise DatasetError(path, f"malformed pickle ({type(error).__name__}: {error})") from None
