"""HDD's annotation index is read without running it: crafted files that named only pandas and numpy
callables crashed, tampered with or exhausted the process through the allow-list unpickler; each is now
a `DatasetError` naming the file. Real pickles of pandas 1.5 and of the installed pandas read the same."""

from __future__ import annotations

import copyreg
import io
import pickle
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from examples.driving.data.errors import DatasetError
from examples.driving.data.hdd import read_events
from examples.driving.data.pickled_frame import read_pickled_index

from .fixtures import assert_error_names, write_hdd
from .test_hdd import _load

DATA = Path(__file__).parent / "data"
EVENTS = pd.DataFrame(
    [(1, 18, 1000.0, 2500.0), (1, 21, 3000.0, 3600.0), (0, 3, 0.0, 4000.0)],
    columns=["layer", "event_type", "start", "end"],
)
EVENTS["session_id"] = "201702271017"
INDEX_PATH = Path("EAF_parsing") / "saved_index.pkl"


def write_index(root: Path, reducers: dict[type, object] | None = None, protocol: int = 4, **entries) -> Path:
    """Pickle ``{'events_pd': EVENTS, 'inv_layer_ix': ..., **entries}`` into ``root``, with ``reducers``
    replacing how objects of some types pickle (``type: lambda obj: reduce tuple``): a crafted file
    that names only pandas' and numpy's own callables."""
    overrides = reducers or {}

    class Crafting(pickle.Pickler):
        def reducer_override(self, obj):
            for kind, reduce in overrides.items():
                if isinstance(obj, kind):
                    return reduce(obj)
            return NotImplemented

    buffer = io.BytesIO()
    Crafting(buffer, protocol=protocol).dump(
        {"events_pd": EVENTS, "inv_layer_ix": {"goal": 0, "cause": 1}, **entries}
    )
    path = root / INDEX_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buffer.getvalue())
    return path


def _block_type():
    from pandas.core.internals.blocks import Block

    return Block


def _unpickle_block():
    from pandas._libs.internals import _unpickle_block

    return _unpickle_block


def _first_block_placed_at(locations):
    """A reducer placing the first block (layer, event_type) at ``locations``, the others as they are."""
    seen = []

    def reduce(block):
        placement = np.array(locations) if not seen else block.mgr_locs.indexer
        seen.append(block)
        return _unpickle_block(), (block.values, placement, block.ndim)

    return {_block_type(): reduce}


def test_a_block_placed_past_the_columns_is_refused_not_written_out_of_bounds(tmp_path):
    # [0, 10**8] for the first block of a 5-column frame: still 5 distinct positions, so pandas' own
    # count check passed and it wrote outside its buffer (SIGSEGV).
    write_index(tmp_path, _first_block_placed_at([0, 10**8]))
    with pytest.raises(DatasetError, match=r"a block places a column at 100000000, outside the 5 columns"):
        read_events(tmp_path)


def test_a_block_placement_outside_the_columns_is_named(tmp_path):
    placed = {
        _block_type(): lambda b: (_unpickle_block(), (b.values, np.arange(len(b.values)) + 10**8, b.ndim))
    }
    write_index(tmp_path, placed)
    with pytest.raises(DatasetError, match=r"places a column at 100000000, outside the 5 columns"):
        read_events(tmp_path)


def test_a_column_in_no_block_is_named(tmp_path):
    from pandas.core.internals.managers import BlockManager

    write_index(tmp_path, {BlockManager: lambda m: (BlockManager, (m.blocks[:-1], m.axes))})
    with pytest.raises(DatasetError, match=r"columns at \[4\] are in no block"):
        read_events(tmp_path)


def test_build_on_a_class_cannot_change_the_class(tmp_path):
    # GLOBAL pandas.Index, then BUILD (None, {'isin': object}): pandas.Index has no __setstate__, so the
    # unpickler set the attribute on the class itself, for the rest of the run.
    isin = pd.Index.isin
    payload = (
        b"\x80\x02}q\x00X\t\x00\x00\x00events_pdq\x01"  # {'events_pd': ...
        b"cpandas\nIndex\nq\x02N}q\x03X\x04\x00\x00\x00isinq\x04c__builtin__\nobject\nq\x05s\x86q\x06b"
        b"s."
    )
    path = tmp_path / INDEX_PATH
    path.parent.mkdir(parents=True)
    path.write_bytes(payload)
    with pytest.raises(DatasetError, match=r"BUILD sets the state of pandas.Index, which is not an object"):
        read_events(tmp_path)
    assert pd.Index.isin is isin


def test_an_array_larger_than_its_bytes_is_refused_before_any_allocation(tmp_path):
    # _reconstruct with shape 2**45 asked numpy for 32 TiB (MemoryError).
    from numpy import ndarray

    def huge(array):
        reconstruct = ndarray.__reduce__(array)[0]
        return reconstruct, (ndarray, (0,), b"b"), (1, (2**45,), array.dtype, False, b"")

    write_index(tmp_path, {ndarray: huge})
    with pytest.raises(
        DatasetError, match=r"dimension must be an integer in \[0, 100000000\], got 35184372088832"
    ):
        read_events(tmp_path)


def test_a_row_axis_of_two_hundred_million_labels_is_refused_without_making_it(tmp_path):
    from pandas.core.indexes.base import _new_Index

    huge = {"name": None, "start": -(10**8), "stop": 10**8, "step": 1}
    write_index(tmp_path, {pd.RangeIndex: lambda index: (_new_Index, (pd.RangeIndex, huge))})
    with pytest.raises(DatasetError, match=r"an axis of 200000000 labels, more than the 100000000"):
        read_events(tmp_path)


def test_a_shape_that_disagrees_with_its_bytes_is_named(tmp_path):
    from numpy import ndarray

    def short(array):
        reconstruct, args, state = ndarray.__reduce__(array)
        return reconstruct, args, (*state[:4], b"\x00" * 3) if array.dtype.kind != "O" else state

    write_index(tmp_path, {ndarray: short})
    with pytest.raises(
        DatasetError, match=r"array of shape \(\d+(, \d+)?\) needs \d+ bytes, the file holds 3"
    ):
        read_events(tmp_path)


class _Crafted:
    """Pickles as whatever ``__reduce__`` the test gives it."""


def test_a_bytearray_of_2_45_is_never_made(tmp_path):
    write_index(tmp_path, {_Crafted: lambda _: (bytearray, (2**45,))}, inv_layer_ix=_Crafted())
    with pytest.raises(DatasetError, match=r"expected plain data, found a call of builtins.bytearray"):
        read_events(tmp_path)


def test_a_dataframe_without_its_state_is_named(tmp_path):
    # Protocol 4 copyreg._reconstructor(DataFrame, object, None) and no BUILD: an AttributeError before.
    write_index(tmp_path, {pd.DataFrame: lambda f: (copyreg._reconstructor, (pd.DataFrame, object, None))})
    with pytest.raises(DatasetError, match=r"pandas(\.core\.frame)?\.DataFrame without its state"):
        read_events(tmp_path)


def test_inv_layer_ix_given_as_a_list_is_named(tmp_path):
    root = write_hdd(tmp_path)
    write_index(root, inv_layer_ix=["goal", "cause"])
    assert_error_names(
        _load, root, "saved_index.pkl", "'inv_layer_ix' must be a dict of layer name to id, got list"
    )


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"\x80\x04\x95", "unreadable pickle"),  # truncated inside a FRAME
        (b"\x80\x02]q\x00(K\x01e", "pickle exhausted before seeing STOP"),
        (b"\x80\x02K\x01K\x02.", "STOP with 2 values on the stack"),
        (b"\x80\x02h\x07.", "memo entry 7, which was never stored"),
        (b"\x80\x02}q\x00]q\x01K\x01s.", "a list cannot be a dict key"),
        (
            b"\x80\x02cposix\nsystem\nX\x02\x00\x00\x00idq\x00\x85R.",
            "expected a dict with the key 'events_pd'",
        ),
        (b"\x80\x02P1\n.", "not allowed in a data file"),
    ],
)
def test_malformed_pickles_are_named(tmp_path, payload, message):
    path = tmp_path / INDEX_PATH
    path.parent.mkdir(parents=True)
    path.write_bytes(payload)
    with pytest.raises(DatasetError, match=message) as caught:
        read_events(tmp_path)
    assert caught.value.path == path


def test_a_dict_key_nested_a_million_deep_is_refused(tmp_path):
    # EMPTY_TUPLE, then a million TUPLE1: hashing the key as a dict key would recurse past the stack.
    payload = b"\x80\x02}" + b")" + b"\x85" * 1_000_000 + b"K\x01s."
    path = tmp_path / INDEX_PATH
    path.parent.mkdir(parents=True)
    path.write_bytes(payload)
    with pytest.raises(DatasetError, match=r"tuples nested more than 100 deep"):
        read_events(tmp_path)


def test_a_list_holding_itself_is_refused_not_followed_forever(tmp_path):
    looped: list = []
    looped.append(looped)
    write_index(tmp_path, inv_layer_ix={"cause": looped})
    with pytest.raises(DatasetError, match=r"nested more than 64 deep"):
        read_events(tmp_path)


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_the_installed_pandas_pickles_read_as_the_frame(tmp_path, protocol):
    write_index(tmp_path, protocol=protocol)
    frame, others = read_pickled_index(tmp_path / INDEX_PATH)
    assert frame.names == ("layer", "event_type", "start", "end", "session_id")
    for name in frame.names:
        np.testing.assert_array_equal(frame.columns[name], EVENTS[name].to_numpy())
    assert others == {"inv_layer_ix": {"goal": 0, "cause": 1}}


def test_categorical_and_object_columns_read_as_their_values(tmp_path):
    events = EVENTS.astype({"session_id": "category"}).assign(layer=EVENTS["layer"].astype(object))
    buffer = pickle.dumps({"events_pd": events}, protocol=4)
    path = tmp_path / INDEX_PATH
    path.parent.mkdir(parents=True)
    path.write_bytes(buffer)
    frame, _ = read_pickled_index(path)
    assert frame.columns["session_id"].tolist() == ["201702271017"] * 3
    assert frame.columns["layer"].tolist() == [1, 1, 0]


@pytest.mark.parametrize(
    "name", ["saved_index_pandas-1.5.3_protocol-2.pkl", "saved_index_pandas-1.5.3_protocol-4.pkl"]
)
def test_an_index_pickled_by_pandas_1_5_reads_as_its_frame(name):
    # Written once by pandas 1.5.3 and numpy 1.26 (the BlockManager's "0.14.1" state, object strings).
    frame, others = read_pickled_index(DATA / name)
    assert frame.names == ("layer", "event_type", "start", "end", "session_id")
    assert frame.columns["event_type"].tolist() == [18, 21, 3]
    assert frame.columns["start"].tolist() == [1000.0, 3000.0, 0.0]
    assert frame.columns["session_id"].tolist() == ["201702271017"] * 3
    assert others["inv_layer_ix"] == {"goal": 0, "cause": 1}
    assert others["event_type_ix"] == {18: "red light", 21: "yellow light"}
