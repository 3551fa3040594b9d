"""HDD's annotation index (a pickled dict holding a pandas DataFrame) read as plain columns.

The file is read by `.pickle_reader`, which runs nothing, and decoded here from the shapes that pandas
(1.x to 3.x) and numpy (1.x and 2.x) pickle a DataFrame to: a ``BlockManager`` of blocks (numpy arrays,
or pandas' string and categorical arrays) with their column placements, and two axes. Every size is
checked against the bytes the file holds before an array is made from them, every placement against
the columns, and nothing is built but numpy arrays of plain dtypes and Python values, so a crafted
file can be refused, never obeyed.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DatasetError
from .pickle_reader import Call, Global, read_pickle_tree

__all__ = ["Frame", "read_pickled_index"]

_DATAFRAME = ("pandas.DataFrame", "pandas.core.frame.DataFrame")
_MANAGER = ("pandas.core.internals.managers.BlockManager", "pandas.core.internals.BlockManager")
_BLOCK = ("pandas._libs.internals._unpickle_block", "pandas.core.internals.blocks.new_block")
_RECONSTRUCTOR = ("copyreg._reconstructor", "copy_reg._reconstructor")
_NDARRAY_RECONSTRUCT = ("numpy.core.multiarray._reconstruct", "numpy._core.multiarray._reconstruct")
_SCALAR = ("numpy.core.multiarray.scalar", "numpy._core.multiarray.scalar")
_FROMBUFFER = ("numpy.core.numeric._frombuffer", "numpy._core.numeric._frombuffer")
_NEW_INDEX = ("pandas.core.indexes.base._new_Index",)
_RANGE_INDEX = ("pandas.RangeIndex", "pandas.core.indexes.range.RangeIndex")
_NDARRAY_BACKED = ("pandas._libs.arrays.__pyx_unpickle_NDArrayBacked",)
_CATEGORICAL = ("pandas.Categorical", "pandas.core.arrays.categorical.Categorical")
_CATEGORICAL_DTYPE = ("pandas.CategoricalDtype", "pandas.core.dtypes.dtypes.CategoricalDtype")
_DTYPE_DESCRIPTION = re.compile(r"[biuf]\d{1,2}|b1|O\d?|[US]\d{1,6}")
_PLAIN = (str, int, float, bool, bytes, type(None))
MAX_ROWS = 100_000_000
MAX_COLUMNS = 10_000
_DEPTH = 64


@dataclass(frozen=True)
class Frame:
    """A DataFrame's columns: ``names`` in order, ``columns[name]`` a 1-D numpy array of ``rows``."""

    names: tuple[Any, ...]
    columns: dict[Any, np.ndarray]
    rows: int


class _Decoder:
    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, message: str) -> DatasetError:
        return DatasetError(self.path, message)

    # ------------------------------------------------------------------------------------ plain values
    def plain(self, node: Any, depth: int = 0) -> Any:
        """A value made only of Python literals and containers; numpy scalars become Python numbers."""
        if depth > _DEPTH:
            raise self.fail(f"values nested more than {_DEPTH} deep (or a container that holds itself)")
        if isinstance(node, _PLAIN):
            return node
        if isinstance(node, (list, tuple, set, frozenset)):
            return type(node)(self.plain(item, depth + 1) for item in node)
        if isinstance(node, dict):
            return {self.plain(key, depth + 1): self.plain(value, depth + 1) for key, value in node.items()}
        if isinstance(node, Call) and node.named(*_SCALAR) and len(node.args) == 2:
            dtype, raw = self.dtype(node.args[0]), self.raw_bytes(node.args[1])
            if dtype.kind == "O" or len(raw) != dtype.itemsize:
                raise self.fail(f"a numpy {dtype} scalar needs {dtype.itemsize} bytes, got {len(raw)}")
            return np.frombuffer(raw, dtype)[0].item()
        raise self.fail(f"expected plain data, found {self.describe(node)}")

    def describe(self, node: Any) -> str:
        if isinstance(node, Call):
            return f"a call of {node.function}"
        if isinstance(node, Global):
            return f"a reference to {node}"
        return f"a {type(node).__name__}"

    def raw_bytes(self, node: Any) -> bytes:
        # Python 2 pickles hold raw data as str; read it back as the latin-1 bytes it was.
        if isinstance(node, bytes):
            return node
        if isinstance(node, str):
            return node.encode("latin-1")
        if isinstance(node, Call) and node.named("_codecs.encode") and len(node.args) == 2:
            text, encoding = node.args
            if isinstance(text, str) and encoding in ("latin1", "latin-1"):
                return text.encode("latin-1")
        raise self.fail(f"expected raw bytes, found {self.describe(node)}")

    def integer(self, node: Any, what: str, low: int = 0, high: int = MAX_ROWS) -> int:
        if isinstance(node, bool) or not isinstance(node, int) or not low <= node <= high:
            raise self.fail(f"{what} must be an integer in [{low}, {high}], got {node!r}")
        return node

    # ---------------------------------------------------------------------------------------- arrays
    def dtype(self, node: Any) -> np.dtype:
        if not (isinstance(node, Call) and node.named("numpy.dtype") and node.args):
            raise self.fail(f"expected a numpy dtype, found {self.describe(node)}")
        description = node.args[0]
        if not isinstance(description, str) or not _DTYPE_DESCRIPTION.fullmatch(description):
            raise self.fail(
                f"numpy dtype {description!r} is not a plain number, boolean, string or object dtype"
            )
        dtype = np.dtype(description)
        if dtype.itemsize == 0:
            raise self.fail(f"numpy dtype {description!r} has no size")
        state = node.state if node.has_state else ()
        order = state[1] if isinstance(state, tuple) and len(state) > 1 else "|"
        if order == "<" and dtype.itemsize > 1:
            dtype = dtype.newbyteorder("<")
        elif order == ">" and dtype.itemsize > 1:
            dtype = dtype.newbyteorder(">")
        elif order not in ("<", ">", "|", "="):
            raise self.fail(f"numpy dtype {description!r} has byte order {order!r}")
        return dtype

    def ndarray(self, node: Call) -> np.ndarray:
        """``_reconstruct(ndarray, (0,), b'b')`` with the state ``(version, shape, dtype, fortran, data)``,
        or protocol 5's ``_frombuffer(data, dtype, shape, order)``."""
        if node.named(*_FROMBUFFER):
            if len(node.args) != 4:
                raise self.fail("numpy's _frombuffer takes (data, dtype, shape, order)")
            raw, dtype_node, shape, order = node.args
            return self.reshaped(shape, dtype_node, order == "F", raw)
        state = node.state if node.has_state else None
        if isinstance(state, tuple) and len(state) == 5:
            state = state[1:]
        if not (isinstance(state, tuple) and len(state) == 4):
            raise self.fail("a numpy array without its (shape, dtype, order, data) state")
        shape, dtype_node, fortran, raw = state
        return self.reshaped(shape, dtype_node, fortran is True, raw)

    def reshaped(self, shape: Any, dtype_node: Any, fortran: bool, raw: Any) -> np.ndarray:
        """The array of ``shape`` and dtype made from ``raw``, once its length is the shape's."""
        if not isinstance(shape, tuple):
            raise self.fail(f"a numpy array's shape must be a tuple, got {self.describe(shape)}")
        dims = tuple(self.integer(d, "a numpy array's dimension") for d in shape)
        count = math.prod(dims)
        dtype = self.dtype(dtype_node)
        if dtype.kind == "O":
            if not isinstance(raw, list) or len(raw) != count:
                held = len(raw) if isinstance(raw, list) else self.describe(raw)
                raise self.fail(
                    f"an object array of shape {dims} needs {count} values, the file holds {held}"
                )
            array = np.empty(count, dtype=object)
            array[:] = [self.plain(value) for value in raw] if count else []
        else:
            data = self.raw_bytes(raw)
            if len(data) != count * dtype.itemsize:
                raise self.fail(
                    f"a {dtype} array of shape {dims} needs {count * dtype.itemsize} bytes, the file holds "
                    f"{len(data)}"
                )
            array = np.frombuffer(data, dtype=dtype).copy()
        return array.reshape(dims, order="F" if fortran else "C")

    def array(self, node: Any) -> np.ndarray:
        """A block's or an index's values: a numpy array, pandas' string array or a categorical."""
        if isinstance(node, Call) and node.named(*_FROMBUFFER):
            return self.ndarray(node)
        if isinstance(node, Call) and node.named(*_NDARRAY_RECONSTRUCT):
            if not (node.args and node.args[0] == Global("numpy", "ndarray")):
                raise self.fail(f"expected a numpy.ndarray, found a reconstruction of {node.args[:1]}")
            return self.ndarray(node)
        if isinstance(node, Call) and node.named(*_NDARRAY_BACKED):
            # pandas' StringArray and Categorical (NDArray-backed): the state is (dtype, ndarray[, attrs]).
            state = node.state if node.has_state else None
            if not (isinstance(state, tuple) and len(state) >= 2) or not node.args:
                raise self.fail("a pandas array without its (dtype, values) state")
            if isinstance(node.args[0], Global) and str(node.args[0]) in _CATEGORICAL:
                return self.categorical({"_dtype": state[0], "_codes": state[1]})
            return self.array(state[1])
        categorical = self.instance(node, _CATEGORICAL)
        if categorical is not None:
            return self.categorical(categorical)
        if (
            isinstance(node, Call)
            and isinstance(node.function, Global)
            and "arrow" in str(node.function).lower()
        ):
            raise self.fail(
                "a column is stored as a pyarrow array, which this reader does not decode; save the index "
                "again without pyarrow strings (pandas.set_option('future.infer_string', False))"
            )
        raise self.fail(f"expected an array of column values, found {self.describe(node)}")

    def instance(self, node: Any, names: tuple[str, ...]) -> Any:
        """The state of ``cls()`` made by ``NEWOBJ`` or ``copyreg._reconstructor(cls, object, None)``."""
        if not isinstance(node, Call):
            return None
        if node.named(*names) and not node.args:
            if not node.has_state:
                raise self.fail(f"{node.function} without its state")
            return node.state
        reconstructed = node.named(*_RECONSTRUCTOR) and len(node.args) == 3
        if reconstructed and isinstance(node.args[0], Global) and str(node.args[0]) in names:
            if node.args[1] not in (Global("builtins", "object"), Global("__builtin__", "object")):
                raise self.fail(f"{node.args[0]} reconstructed from {node.args[1]}, expected object")
            if not node.has_state:
                raise self.fail(f"{node.args[0]} without its state")
            return node.state
        return None

    def categorical(self, state: Any) -> np.ndarray:
        if not isinstance(state, dict):
            raise self.fail("a categorical column's state must be a dict")
        codes = self.array(state.get("_ndarray", state.get("_codes")))
        dtype_state = self.instance(state.get("_dtype"), _CATEGORICAL_DTYPE)
        if not isinstance(dtype_state, dict) or (
            "categories" not in dtype_state and "_categories" not in dtype_state
        ):
            raise self.fail("a categorical column without its categories")
        categories = self.index(dtype_state.get("categories", dtype_state.get("_categories")), MAX_COLUMNS)
        if (
            codes.ndim != 1
            or codes.dtype.kind not in "iu"
            or (codes >= len(categories)).any()
            or (codes < -1).any()
        ):
            raise self.fail(f"a categorical column's codes must be integers in [-1, {len(categories)})")
        values = np.empty(len(codes), dtype=object)
        values[:] = [None if code < 0 else categories[code] for code in codes.tolist()]
        return values

    def index(self, node: Any, limit: int = MAX_ROWS) -> np.ndarray | range:
        """An axis: ``_new_Index(cls, {'data': ...})``, or a RangeIndex's start, stop and step as a
        ``range`` (never made into an array: a crafted one could name 10**8 labels); at most ``limit``."""
        if not (isinstance(node, Call) and node.named(*_NEW_INDEX) and len(node.args) == 2):
            raise self.fail(f"expected a pandas Index, found {self.describe(node)}")
        cls, attributes = node.args
        if not isinstance(attributes, dict):
            raise self.fail(f"a pandas Index's attributes must be a dict, got {self.describe(attributes)}")
        if isinstance(cls, Global) and str(cls) in _RANGE_INDEX:
            start = self.integer(attributes.get("start", 0), "a RangeIndex's start", -MAX_ROWS, MAX_ROWS)
            stop = self.integer(attributes.get("stop"), "a RangeIndex's stop", -MAX_ROWS, MAX_ROWS)
            step = self.integer(attributes.get("step", 1), "a RangeIndex's step", -MAX_ROWS, MAX_ROWS)
            if step == 0:
                raise self.fail("a RangeIndex's step must not be 0")
            labels = range(start, stop, step)
            if len(labels) > limit:
                raise self.fail(f"an axis of {len(labels)} labels, more than the {limit} an index may have")
            return labels
        values = self.array(attributes.get("data"))
        if values.ndim != 1:
            raise self.fail(f"an Index must be 1-D, got shape {values.shape}")
        return values

    # ------------------------------------------------------------------------------------ the frame
    def frame(self, node: Any) -> Frame:
        state = self.instance(node, _DATAFRAME)
        if state is None:
            raise self.fail(f"'events_pd' must be a pandas DataFrame, got {self.describe(node)}")
        if not isinstance(state, dict):
            raise self.fail("a DataFrame's state must be a dict")
        manager = state.get("_mgr", state.get("_data"))
        if isinstance(manager, Call) and manager.named(*_MANAGER) and len(manager.args) == 2:
            blocks, axes = manager.args  # pandas >= 2: BlockManager(blocks, axes)
            if not isinstance(blocks, (tuple, list)) or not isinstance(axes, (tuple, list)):
                raise self.fail("a DataFrame's BlockManager needs a tuple of blocks and a list of axes")
            return self.assemble([self.block(b) for b in blocks], axes)
        manager_state = self.instance(manager, _MANAGER)
        if manager_state is None:
            raise self.fail(
                f"a DataFrame's data must be a pandas BlockManager, found {self.describe(manager)}"
            )
        # pandas 0.14.1 to 1.x: (axes, values, items, {"0.14.1": {"axes": [...], "blocks": [...]}}).
        extra = manager_state[3] if isinstance(manager_state, tuple) and len(manager_state) == 4 else None
        layout = extra.get("0.14.1") if isinstance(extra, dict) else None
        if not isinstance(layout, dict) or not isinstance(layout.get("blocks"), list):
            raise self.fail("a BlockManager state of an unknown pandas version (expected the 0.14.1 layout)")
        blocks = []
        for block in layout["blocks"]:
            if not isinstance(block, dict) or "values" not in block or "mgr_locs" not in block:
                raise self.fail("each block needs 'values' and 'mgr_locs'")
            blocks.append((self.array(block["values"]), self.placement(block["mgr_locs"])))
        axes = layout.get("axes")
        if not isinstance(axes, list):
            raise self.fail("a BlockManager state without its axes")
        return self.assemble(blocks, axes)

    def block(self, node: Any) -> tuple[np.ndarray, list[int]]:
        if not (isinstance(node, Call) and node.named(*_BLOCK) and len(node.args) >= 2):
            raise self.fail(f"expected a pandas block, found {self.describe(node)}")
        return self.array(node.args[0]), self.placement(node.args[1])

    def placement(self, node: Any) -> list[int]:
        """A block's column positions: a slice or an integer array."""
        if isinstance(node, Call) and node.named("builtins.slice", "__builtin__.slice"):
            start, stop, step = (*node.args, None, None, None)[:3]
            start = 0 if start is None else self.integer(start, "a block's first column")
            stop = self.integer(stop, "a block's last column")
            step = 1 if step is None else self.integer(step, "a block's column step", 1)
            return list(range(start, stop, step))
        locations = self.array(node)
        if locations.ndim != 1 or locations.dtype.kind not in "iu":
            raise self.fail(
                f"a block's column positions must be 1-D integers, got {locations.dtype} {locations.shape}"
            )
        return [int(v) for v in locations]

    def assemble(self, blocks: list[tuple[np.ndarray, list[int]]], axes: Any) -> Frame:
        if len(axes) != 2:
            raise self.fail(f"a DataFrame has two axes, this one has {len(axes)}")
        names, rows = self.index(axes[0], MAX_COLUMNS), len(self.index(axes[1]))
        columns: dict[int, np.ndarray] = {}
        for values, locations in blocks:
            grid = values if values.ndim == 2 else values.reshape(1, -1)
            if grid.ndim != 2 or grid.shape != (len(locations), rows):
                raise self.fail(
                    f"a block of shape {values.shape} does not fit its {len(locations)} columns of {rows} rows"
                )
            for position, column in zip(locations, grid):
                if not 0 <= position < len(names):
                    raise self.fail(
                        f"a block places a column at {position}, outside the {len(names)} columns"
                    )
                if position in columns:
                    raise self.fail(f"two blocks place a column at {position}")
                columns[position] = column
        missing = sorted(set(range(len(names))) - set(columns))
        if missing:
            raise self.fail(f"columns at {missing} are in no block")
        labels = tuple(self.plain(name) for name in (names if isinstance(names, range) else names.tolist()))
        if len(set(labels)) != len(labels):
            raise self.fail(f"duplicate column names in {labels}")
        return Frame(labels, {label: columns[position] for position, label in enumerate(labels)}, rows)


def read_pickled_index(path: Path) -> tuple[Frame, dict[Any, Any]]:
    """``saved_index.pkl``: the ``events_pd`` frame and the other entries as plain values.
    `DatasetError` names the path and what is wrong."""
    tree = read_pickle_tree(path)
    decoder = _Decoder(path)
    if not isinstance(tree, dict) or "events_pd" not in tree:
        raise DatasetError(path, f"expected a dict with the key 'events_pd', found {decoder.describe(tree)}")
    frame = decoder.frame(tree["events_pd"])
    return frame, {key: decoder.plain(value) for key, value in tree.items() if key != "events_pd"}
