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
from collections.abc import Sequence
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
_DTYPE_DESCRIPTION = re.compile(r"b1|[iu][1248]|f[248]|O[48]?|[US][1-9]\d{0,5}")
_PLAIN = (str, int, float, bool, bytes, type(None))
_LABELS = (str, int, float, bool, type(None))
_NOT_DECODED: Any = object()
MAX_ROWS = 100_000_000
MAX_COLUMNS = 10_000
_DEPTH = 64
_INTEGER_BITS = 64
"""An integer value wider than numpy's int64 and uint64 holds no event's field, and printing a 5,000-digit
one is refused by Python: such a value is refused when decoded."""
_FREE_VALUES = 1_000_000
"""Values decoded beyond one per byte of the file: each real value costs at least a byte, so a file that
decodes to more repeats shared values (``a = [a, a]`` nested 40 deep names 2**40 paths in 1.7 KB)."""


@dataclass(frozen=True)
class Frame:
    """A DataFrame's columns: ``names`` in order, ``columns[name]`` a 1-D numpy array of ``rows``."""

    names: tuple[Any, ...]
    columns: dict[Any, np.ndarray]
    rows: int


class _Decoder:
    def __init__(self, path: Path, size: int) -> None:
        self.path = path
        self.budget = size + _FREE_VALUES
        self.left = self.budget
        # Each shared node (a memo entry the file refers to twice) is decoded once, by id; the tree that
        # holds the nodes keeps them alive while the decoder runs.
        self.decoded: dict[int, Any] = {}

    def fail(self, message: str) -> DatasetError:
        return DatasetError(self.path, message)

    def charge(self, values: int) -> None:
        """Count ``values`` decoded; refused past the budget (the file's bytes and `_FREE_VALUES`)."""
        self.left -= values
        if self.left < 0:
            raise self.fail(
                f"the file decodes to more than {self.budget} values, more than its size allows: it "
                "repeats shared values"
            )

    # ------------------------------------------------------------------------------------ plain values
    def plain(self, node: Any, depth: int = 0) -> Any:
        """A value made only of Python literals and containers; numpy scalars become Python numbers. A
        node the file shares is decoded once and shared in the result."""
        if depth > _DEPTH:
            raise self.fail(f"values nested more than {_DEPTH} deep (or a container that holds itself)")
        if isinstance(node, int) and not isinstance(node, bool) and node.bit_length() > _INTEGER_BITS:
            raise self.fail(f"an integer of {node.bit_length()} bits, wider than the 64 an index holds")
        if isinstance(node, _PLAIN):
            self.charge(1)
            return node
        known = self.decoded.get(id(node), _NOT_DECODED)
        if known is not _NOT_DECODED:
            return known
        self.charge(1)  # its items are counted as they are decoded
        decoded = self.plain_node(node, depth)
        self.decoded[id(node)] = decoded
        return decoded

    def plain_node(self, node: Any, depth: int) -> Any:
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
            return self.latin1(node)
        if isinstance(node, Call) and node.named("_codecs.encode") and len(node.args) == 2:
            text, encoding = node.args
            if isinstance(text, str) and encoding in ("latin1", "latin-1"):
                return self.latin1(text)
        raise self.fail(f"expected raw bytes, found {self.describe(node)}")

    def latin1(self, text: str) -> bytes:
        try:
            return text.encode("latin-1")
        except UnicodeEncodeError as error:
            raise self.fail(
                f"raw data stored as text holds {text[error.start]!r} at {error.start}, which is not a byte "
                "(latin-1)"
            ) from None

    def integer(self, node: Any, what: str, low: int = 0, high: int = MAX_ROWS) -> int:
        if isinstance(node, bool) or not isinstance(node, int) or not low <= node <= high:
            raise self.fail(f"{what} must be an integer in [{low}, {high}], got {self.shown(node)}")
        return node

    def shown(self, value: Any) -> str:
        """``value`` for a message: a short literal as it is, anything else by its kind (the repr of a
        crafted integer or string could be megabytes, or refused by Python)."""
        if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > _INTEGER_BITS:
            return f"an integer of {value.bit_length()} bits"
        if isinstance(value, (*_PLAIN,)) and len(repr(value)) <= 80:
            return repr(value)
        return self.describe(value)

    # ---------------------------------------------------------------------------------------- arrays
    def dtype(self, node: Any) -> np.dtype:
        if not (isinstance(node, Call) and node.named("numpy.dtype") and node.args):
            raise self.fail(f"expected a numpy dtype, found {self.describe(node)}")
        description = node.args[0]
        if not isinstance(description, str) or not _DTYPE_DESCRIPTION.fullmatch(description):
            raise self.fail(
                f"numpy dtype {self.shown(description)} is not a plain number, boolean, string or object dtype"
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
            raise self.fail(f"numpy dtype {description!r} has byte order {self.shown(order)}")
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
        if len(shape) > 32:
            raise self.fail(f"a numpy array of {len(shape)} dimensions, more than numpy's 32")
        dims = tuple(self.integer(d, "a numpy array's dimension") for d in shape)
        count = math.prod(dims)
        dtype = self.dtype(dtype_node)
        if dtype.kind != "O":  # an object array's values are counted as they are decoded
            self.charge(count)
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

    def array(self, node: Any, depth: int = 0) -> np.ndarray:
        """A block's or an index's values: a numpy array, pandas' string array or a categorical."""
        if depth > _DEPTH:
            raise self.fail(f"arrays wrapped more than {_DEPTH} deep")
        if isinstance(node, Call) and node.named(*_FROMBUFFER):
            return self.ndarray(node)
        if isinstance(node, Call) and node.named(*_NDARRAY_RECONSTRUCT):
            if not (node.args and node.args[0] == Global("numpy", "ndarray")):
                shown = self.describe(node.args[0]) if node.args else "nothing"
                raise self.fail(f"expected a numpy.ndarray, found a reconstruction of {shown}")
            return self.ndarray(node)
        if isinstance(node, Call) and node.named(*_NDARRAY_BACKED):
            # pandas' StringArray and Categorical (NDArray-backed): the state is (dtype, ndarray[, attrs]).
            state = node.state if node.has_state else None
            if not (isinstance(state, tuple) and len(state) >= 2) or not node.args:
                raise self.fail("a pandas array without its (dtype, values) state")
            if isinstance(node.args[0], Global) and str(node.args[0]) in _CATEGORICAL:
                return self.categorical({"_dtype": state[0], "_codes": state[1]}, depth + 1)
            return self.array(state[1], depth + 1)
        categorical = self.instance(node, _CATEGORICAL)
        if categorical is not None:
            return self.categorical(categorical, depth + 1)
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

    def categorical(self, state: Any, depth: int = 0) -> np.ndarray:
        if not isinstance(state, dict):
            raise self.fail("a categorical column's state must be a dict")
        codes = self.array(state.get("_ndarray", state.get("_codes")), depth + 1)
        dtype_state = self.instance(state.get("_dtype"), _CATEGORICAL_DTYPE)
        if not isinstance(dtype_state, dict) or (
            "categories" not in dtype_state and "_categories" not in dtype_state
        ):
            raise self.fail("a categorical column without its categories")
        categories = self.index(
            dtype_state.get("categories", dtype_state.get("_categories")), MAX_COLUMNS, depth + 1
        )
        if (
            codes.ndim != 1
            or codes.dtype.kind not in "iu"
            or (codes >= len(categories)).any()
            or (codes < -1).any()
        ):
            raise self.fail(f"a categorical column's codes must be integers in [-1, {len(categories)})")
        self.charge(len(codes))
        values = np.empty(len(codes), dtype=object)
        values[:] = [None if code < 0 else categories[code] for code in codes.tolist()]
        return values

    def index(self, node: Any, limit: int = MAX_ROWS, depth: int = 0) -> np.ndarray | range:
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
        values = self.array(attributes.get("data"), depth + 1)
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
            names, rows = self.axes(axes)  # first: each block's placement is checked against them
            return self.assemble([self.block(b, len(names)) for b in blocks], names, rows)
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
        axes = layout.get("axes")
        if not isinstance(axes, list):
            raise self.fail("a BlockManager state without its axes")
        names, rows = self.axes(axes)
        blocks = []
        for block in layout["blocks"]:
            if not isinstance(block, dict) or "values" not in block or "mgr_locs" not in block:
                raise self.fail("each block needs 'values' and 'mgr_locs'")
            blocks.append((self.array(block["values"]), self.placement(block["mgr_locs"], len(names))))
        return self.assemble(blocks, names, rows)

    def axes(self, axes: Any) -> tuple[np.ndarray | range, int]:
        """The column labels and the number of rows."""
        if len(axes) != 2:
            raise self.fail(f"a DataFrame has two axes, this one has {len(axes)}")
        return self.index(axes[0], MAX_COLUMNS), len(self.index(axes[1]))

    def block(self, node: Any, columns: int) -> tuple[np.ndarray, Sequence[int]]:
        if not (isinstance(node, Call) and node.named(*_BLOCK) and len(node.args) >= 2):
            raise self.fail(f"expected a pandas block, found {self.describe(node)}")
        return self.array(node.args[0]), self.placement(node.args[1], columns)

    def placement(self, node: Any, columns: int) -> Sequence[int]:
        """A block's column positions, a slice or an integer array, each checked to be one of the
        ``columns`` before anything is made from it (a crafted slice could name 10**8)."""
        if isinstance(node, Call) and node.named("builtins.slice", "__builtin__.slice"):
            start, stop, step = (*node.args, None, None, None)[:3]
            start = 0 if start is None else self.integer(start, "a block's first column")
            stop = self.integer(stop, "a block's last column")
            step = 1 if step is None else self.integer(step, "a block's column step", 1)
            positions = range(start, stop, step)
            if len(positions) and positions[-1] >= columns:
                raise self.fail(f"a block places a column at {positions[-1]}, outside the {columns} columns")
            return positions
        locations = self.array(node)
        if locations.ndim != 1 or locations.dtype.kind not in "iu":
            raise self.fail(
                f"a block's column positions must be 1-D integers, got {locations.dtype} {locations.shape}"
            )
        return [int(v) for v in locations]

    def assemble(
        self, blocks: list[tuple[np.ndarray, Sequence[int]]], names: np.ndarray | range, rows: int
    ) -> Frame:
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
        for label in labels:
            if not isinstance(label, _LABELS):
                raise self.fail(f"a column label must be a string or a number, got {self.describe(label)}")
        if len(set(labels)) != len(labels):
            raise self.fail(f"duplicate column names in {labels}")
        return Frame(labels, {label: columns[position] for position, label in enumerate(labels)}, rows)


def read_pickled_index(path: Path) -> tuple[Frame, dict[Any, Any]]:
    """``saved_index.pkl``: the ``events_pd`` frame and the other entries as plain values.
    `DatasetError` names the path and what is wrong."""
    tree = read_pickle_tree(path)
    decoder = _Decoder(path, path.stat().st_size)
    if not isinstance(tree, dict) or "events_pd" not in tree:
        raise DatasetError(path, f"expected a dict with the key 'events_pd', found {decoder.describe(tree)}")
    try:
        frame = decoder.frame(tree["events_pd"])
        others = {key: decoder.plain(value) for key, value in tree.items() if key != "events_pd"}
    except DatasetError:
        raise
    except (TypeError, ValueError, OverflowError, ArithmeticError, RecursionError, UnicodeError) as error:
        # A shape no check above foresaw: still the file's fault, and named as such.
        raise DatasetError(path, f"malformed annotation index ({type(error).__name__}: {error})") from None
    return frame, others
