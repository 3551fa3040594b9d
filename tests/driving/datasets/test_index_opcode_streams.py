"""The annotation-index reader on generated opcode streams and on damaged real indexes: it always
returns or raises `DatasetError`, never another error, within time and memory in proportion to the
file (hypothesis)."""

from __future__ import annotations

import struct
import time
import tracemalloc

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from examples.driving.data.errors import DatasetError
from examples.driving.data.pickled_frame import read_pickled_index

from .test_hdd_index import write_index

# Opcodes that take no argument: containers, marks, the stack, calls and the memo.
BARE = [b"(", b")", b"]", b"}", b"\x8f", b"\x85", b"\x86", b"\x87", b"t", b"l", b"d", b"a", b"e", b"s",
        b"u", b"\x90", b"\x91", b"\x94", b"0", b"1", b"2", b"N", b"\x88", b"\x89", b"R", b"b", b"\x81",
        b"\x92", b"o", b"\x93"]  # fmt: skip
# The names a DataFrame's pickle uses, and some it must not.
NAMES = ["events_pd", "numpy", "ndarray", "dtype", "i8", "f8", "O8", "<", "|", "pandas", "_new_Index",
         "builtins", "slice", "object", "copyreg", "_reconstructor", "_codecs", "encode", "latin1",
         "posix", "system", "data", "start", "stop", "_mgr", "0.14.1", "blocks", "axes", "values"]  # fmt: skip
GLOBALS = [
    "numpy.core.multiarray _reconstruct", "numpy._core.multiarray _reconstruct", "numpy dtype",
    "numpy ndarray", "pandas.core.frame DataFrame", "pandas.core.internals.managers BlockManager",
    "pandas._libs.internals _unpickle_block", "pandas.core.indexes.base _new_Index", "pandas RangeIndex",
    "builtins slice", "builtins object", "copyreg _reconstructor", "numpy.core.multiarray scalar",
    "_codecs encode", "pandas.core.arrays.categorical Categorical", "pandas CategoricalDtype",
    "pandas._libs.arrays __pyx_unpickle_NDArrayBacked", "os system",
]  # fmt: skip


def _text(value: str) -> bytes:
    raw = value.encode("utf-8")
    return b"\x8c" + bytes([len(raw)]) + raw


byte = st.integers(0, 255).map(lambda b: bytes([b]))
opcode = st.one_of(
    st.sampled_from(BARE),
    st.builds(lambda b: b"K" + b, byte),  # BININT1
    st.integers(-(2**31), 2**31 - 1).map(lambda n: b"J" + struct.pack("<i", n)),
    st.builds(lambda b: b"h" + b, st.integers(0, 7).map(lambda b: bytes([b]))),  # BINGET
    st.builds(lambda b: b"q" + b, st.integers(0, 7).map(lambda b: bytes([b]))),  # BINPUT
    st.sampled_from(NAMES).map(_text),
    st.sampled_from(GLOBALS).map(lambda name: b"c" + name.replace(" ", "\n").encode() + b"\n"),
    st.binary(max_size=40).map(lambda raw: b"C" + bytes([len(raw)]) + raw),  # SHORT_BINBYTES
    st.binary(min_size=1, max_size=9).map(lambda raw: b"\x8a" + bytes([len(raw)]) + raw),  # LONG1
    st.floats(allow_nan=True).map(lambda x: b"G" + struct.pack(">d", x)),
    st.binary(min_size=1, max_size=4),  # anything at all
)


# A short run of opcodes, repeated: how a small file names a deep or widely shared structure.
run = st.tuples(st.lists(opcode, min_size=1, max_size=4), st.integers(1, 64)).map(
    lambda pair: b"".join(pair[0]) * pair[1]
)


def _assert_read_or_refused(path) -> None:
    size = path.stat().st_size
    tracemalloc.start()
    start = time.perf_counter()
    refused: DatasetError | None = None
    try:
        read_pickled_index(path)
    except DatasetError as error:
        refused = error
    finally:
        elapsed = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert refused is None or refused.path == path
    # Generous constants (a slow machine, tracemalloc's own cost), but in proportion to the file.
    assert elapsed < 2.0 + 50e-6 * size, (elapsed, size)
    assert peak < (32 << 20) + 2000 * size, (peak, size)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    body=st.lists(st.one_of(opcode, run), max_size=60).map(b"".join),
    as_events=st.booleans(),
    protocol=st.sampled_from([b"\x80\x02", b"\x80\x04", b""]),
)
def test_any_opcode_stream_is_read_or_refused_as_a_dataset_error(tmp_path, body, as_events, protocol):
    # As the value of 'events_pd' the stream reaches the frame decoder; alone, the dict check.
    payload = protocol + (b"}" + _text("events_pd") + body + b"s." if as_events else body + b".")
    path = tmp_path / "saved_index.pkl"
    path.write_bytes(payload)
    _assert_read_or_refused(path)


def _list_level(level: int) -> bytes:
    """``[a, a]`` of the value ``a`` on the stack, ``a`` memoized as entry ``level``."""
    get = b"j" + struct.pack("<I", level)
    return b"\x94" + b"0" + b"(" + get + get + b"l"


# How a value of ``2**depth`` paths through ``depth`` objects is made, one level at a time.
SHARING = {
    "tuple": lambda level: b"2\x86",  # (a, a)
    "list": _list_level,  # [a, a]
    "frozenset of tuples": lambda level: b"2\x86" if level % 2 else b"2\x86(2\x91\x86",
}
CONTEXTS = {
    # Where the shared value sits in the file: beside the events, as a dict key, in a frozenset.
    "value": lambda x: b"}(" + _text("events_pd") + b"N" + _text("inv_layer_ix") + x + b"u.",
    "key": lambda x: b"}(" + x + b"K\x01u.",
    "frozenset": lambda x: b"(" + x + b"\x91.",
    "events": lambda x: b"}(" + _text("events_pd") + x + b"u.",
}


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    seed=st.sampled_from([b")", b"N", b"K\x07", _text("start"), b"]", b"cnumpy\ndtype\n"]),
    sharing=st.sampled_from(sorted(SHARING)),
    depth=st.integers(1, 120),
    context=st.sampled_from(sorted(CONTEXTS)),
)
def test_a_value_shared_along_many_levels_costs_in_proportion_to_the_file(
    tmp_path, seed, sharing, depth, context
):
    body = seed + b"".join(SHARING[sharing](level) for level in range(depth))
    path = tmp_path / "saved_index.pkl"
    path.write_bytes(b"\x80\x02" + CONTEXTS[context](body))
    _assert_read_or_refused(path)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    protocol=st.sampled_from([2, 4, 5]),
    edits=st.lists(
        st.tuples(st.sampled_from(["replace", "insert", "delete", "repeat"]), st.floats(0, 1), opcode),
        min_size=1,
        max_size=6,
    ),
)
def test_a_damaged_real_index_is_read_or_refused_as_a_dataset_error(tmp_path, protocol, edits):
    path = write_index(tmp_path / "hdd", protocol=protocol)
    data = bytearray(path.read_bytes())
    for kind, where, fragment in edits:
        at = int(where * (len(data) - 1))
        if kind == "replace":
            data[at : at + len(fragment)] = fragment
        elif kind == "insert":
            data[at:at] = fragment
        elif kind == "delete":
            del data[at : at + len(fragment)]
        else:  # a span of the file repeated in place, as a crafted file repeats a structure
            data[at:at] = data[at : at + 64] * 8
    path.write_bytes(bytes(data))
    _assert_read_or_refused(path)
