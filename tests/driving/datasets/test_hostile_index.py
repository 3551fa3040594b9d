"""Crafted annotation indexes that cost time or memory out of proportion to their size, or that reached
the loader's callers as errors other than `DatasetError`: each is refused quickly, naming the file, and
the commands print one ``error:`` line with exit code 2."""

from __future__ import annotations

import io
import pickle
import struct
import time
import tracemalloc

import numpy as np
import pytest

from examples.driving.cli.parser import main
from examples.driving.data.errors import DatasetError
from examples.driving.data.hdd import read_events
from examples.driving.data.pickle_reader import MAX_OPCODES

try:
    from numpy._core.multiarray import _reconstruct as _RECONSTRUCT
except ImportError:  # numpy 1
    from numpy.core.multiarray import _reconstruct as _RECONSTRUCT

from .test_hdd_index import EVENTS, INDEX_PATH, _block_type, _unpickle_block, write_index


def _refused(root, message):
    """``read_events(root)`` raises a DatasetError matching ``message`` about the index file."""
    with pytest.raises(DatasetError, match=message) as caught:
        read_events(root)
    assert caught.value.path == root / INDEX_PATH
    return caught.value


def _write(root, payload: bytes):
    path = root / INDEX_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(payload)
    return path


def test_a_list_shared_along_forty_levels_is_decoded_once(tmp_path):
    # a = [a, a], 40 deep: 2**40 paths through 40 objects. Copied once per path, 2**20 took 24 s.
    shared: list = []
    for _ in range(40):
        shared = [shared, shared]
    path = write_index(tmp_path, event_type_ix=shared)
    assert path.stat().st_size < 2000
    start = time.perf_counter()
    events = read_events(tmp_path)  # the shared entry is not used: the events read as they are
    assert time.perf_counter() - start < 5
    np.testing.assert_array_equal(events["event_type"], [18, 21])


def test_the_cause_layer_id_must_be_a_number_or_a_name(tmp_path):
    # Printed as text, the shared list above would be 2**40 entries long.
    shared: list = []
    for _ in range(40):
        shared = [shared, shared]
    write_index(tmp_path, inv_layer_ix={"cause": shared})
    _refused(tmp_path, r"'inv_layer_ix'\['cause'\] must be a layer id \(a number or a name\), got a list")


def test_a_list_shared_by_two_thousand_columns_is_refused_past_the_files_size(tmp_path):
    # 2,000 one-column blocks whose values all name one list of 2,000 strings: 4 million cells from a
    # file of about 100 KB (a column's values are an array of their own, made for each block).
    import pandas as pd
    from pandas.core.internals.managers import BlockManager

    rows = [f"s{i}" for i in range(2000)]

    class Values:
        pass

    class Block:
        def __init__(self, column):
            self.column = column

    class Crafting(pickle.Pickler):
        def reducer_override(self, obj):
            if isinstance(obj, BlockManager):
                return BlockManager, (tuple(Block(i) for i in range(2000)), obj.axes)
            if isinstance(obj, Block):
                return _unpickle_block(), (Values(), np.array([obj.column]), 2)
            if isinstance(obj, Values):
                state = (1, (1, len(rows)), np.dtype(object), False, rows)
                return _RECONSTRUCT, (np.ndarray, (0,), b"b"), state
            return NotImplemented

    frame = pd.DataFrame({f"c{i}": rows for i in range(2000)}, dtype=object)
    buffer = io.BytesIO()
    Crafting(buffer, protocol=4).dump({"events_pd": frame})
    path = _write(tmp_path, buffer.getvalue())
    assert path.stat().st_size < 200_000
    _refused(tmp_path, r"decodes to more than \d+ values, more than its size allows")


def test_a_slice_placement_is_checked_before_it_is_expanded(tmp_path):
    seen = []

    def reduce(block):
        placement = slice(0, 10**8) if not seen else block.mgr_locs.indexer
        seen.append(block)
        return _unpickle_block(), (block.values, placement, block.ndim)

    write_index(tmp_path, {_block_type(): reduce})
    tracemalloc.start()
    try:
        _refused(tmp_path, "a block places a column at 99999999, outside the 5 columns")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50 << 20, peak  # expanded, the slice alone was 10**8 integers (3.6 GB)


def test_opcodes_past_the_limit_are_refused_before_they_run_out_the_memory(tmp_path):
    # EMPTY_SET then POP, again and again: no value survives, but each opcode costs time.
    _write(tmp_path, b"\x80\x04" + b"\x8f0" * (MAX_OPCODES // 2 + 1) + b"N.")
    _refused(tmp_path, f"more than {MAX_OPCODES} opcodes")


def test_a_stack_of_a_million_values_is_refused(tmp_path):
    _write(tmp_path, b"\x80\x04" + b"N" * 1_000_002 + b".")
    _refused(tmp_path, "more than 1000000 values on the stack at once")


def _dtype_reducer(description):
    def reduce(dtype):
        if dtype.kind != "i":
            return NotImplemented
        return np.dtype, (description, False, True), (3, "<", None, None, None, -1, -1, 0)

    return {np.dtype: reduce}


@pytest.mark.parametrize("description", ["i3", "f3", "u16", "V8", "M8"])
def test_a_dtype_numpy_does_not_know_or_the_reader_does_not_decode_is_named(tmp_path, description):
    write_index(tmp_path, _dtype_reducer(description))
    _refused(tmp_path, f"numpy dtype '{description}' is not a plain number")


def test_a_list_as_a_column_label_is_named(tmp_path):
    import pandas as pd
    from pandas.core.indexes.base import _new_Index

    def reduce(index):
        if len(index) != 5 or not isinstance(index[0], str):  # the columns, not the rows
            return NotImplemented
        labels = np.empty(5, dtype=object)
        labels[:] = [["layer"], "event_type", "start", "end", "session_id"]
        return _new_Index, (pd.Index, {"data": labels, "name": None})

    write_index(tmp_path, {pd.Index: reduce})
    _refused(tmp_path, "a column label must be a string or a number, got a list")


def _float_data_as_text(text):
    """Protocol 2 keeps an array's bytes as latin-1 text: here, text that is not latin-1."""

    def reduce(array):
        if array.dtype != np.float64:
            return NotImplemented
        state = (1, array.shape, array.dtype, False, text * (array.nbytes // len(text.encode("utf-8"))))
        return _RECONSTRUCT, (np.ndarray, (0,), b"b"), state

    return {np.ndarray: reduce}


def test_raw_data_that_is_not_latin_1_is_named(tmp_path):
    write_index(tmp_path, _float_data_as_text("\u20ac\u20ac"), protocol=2)
    _refused(tmp_path, r"raw data stored as text holds '€' at 0, which is not a byte")


@pytest.mark.parametrize("value", [10**400, 10**5000, -(2**64)], ids=["1e400", "5001 digits", "-2^64"])
def test_an_integer_wider_than_64_bits_is_named(tmp_path, value):
    events = EVENTS.astype({"layer": object})
    events.loc[0, "layer"] = value
    buffer = pickle.dumps({"events_pd": events}, protocol=4)
    _write(tmp_path, buffer)
    _refused(tmp_path, r"an integer of \d+ bits, wider than the 64 an index holds")


def test_a_hundred_thousand_nested_calls_are_named_not_a_recursion_error(tmp_path):
    # The first block's values: _reconstruct(int(slice(slice(...(None))))), 100,000 calls deep.
    marker = 123456789

    class Marker:
        pass

    class Crafting(pickle.Pickler):
        def reducer_override(self, obj):
            if isinstance(obj, Marker):
                return int, (marker,)
            if isinstance(obj, np.ndarray) and obj.dtype == np.int64:
                return _RECONSTRUCT, (Marker(), (0,), b"b")
            return NotImplemented

    buffer = io.BytesIO()
    Crafting(buffer, protocol=2).dump({"events_pd": EVENTS})
    count = 100_000
    nested = b"cbuiltins\nslice\n" * count + b"N\x85R" + b"\x85R" * (count - 1)
    payload = buffer.getvalue().replace(b"J" + struct.pack("<i", marker), nested, 1)
    _write(tmp_path, payload)
    _refused(tmp_path, "expected a numpy.ndarray, found a reconstruction of a call of")


@pytest.mark.parametrize(
    "case",
    ["shared", "dtype", "latin-1", "integer"],
)
def test_the_command_prints_one_error_line_and_exits_2(tmp_path, capsys, case):
    root = tmp_path / "hdd"
    if case == "shared":
        shared: list = []
        for _ in range(40):
            shared = [shared, shared]
        write_index(root, inv_layer_ix={"cause": shared})
    elif case == "dtype":
        write_index(root, _dtype_reducer("i3"))
    elif case == "latin-1":
        write_index(root, _float_data_as_text("\u20ac\u20ac"), protocol=2)
    else:
        events = EVENTS.astype({"start": object})
        events.loc[0, "start"] = 10**400
        _write(root, pickle.dumps({"events_pd": events}, protocol=4))
    arguments = ["train", "--data", "hdd", "--data-dir", str(root), "--steps", "1", "--no-progress"]
    assert main([*arguments, "--out", str(tmp_path / "run")]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"error: {root / INDEX_PATH}: "), error
    assert error.count("\n") == 1, error
