"""Reading a pickle without running it: its opcodes become a tree of plain values and named calls.

A pickle is a program: ``GLOBAL`` names a callable, ``REDUCE`` calls it, ``BUILD`` sets an object's
state. Unpickling with an allow-list still calls the allowed callables with the file's arguments, and
pandas' and numpy's own reconstructors trust them (a block placement past the frame's columns writes
outside pandas' buffer; ``BUILD`` on a class sets attributes on the class itself). This reader executes
nothing and imports nothing: a ``GLOBAL`` becomes a `Global` naming it, a call becomes a `Call` holding
its arguments and the state ``BUILD`` gave it, and what the data means is left to a decoder that knows
the few shapes it accepts (`.pickled_frame`).
"""

from __future__ import annotations

import io
import pickletools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import DatasetError

__all__ = ["Call", "Global", "read_pickle_tree"]

MAX_BYTES = 256 << 20
"""The largest file read (256 MiB; HDD's annotation index is a few MB: 100,000 events pickle to 4 MB)."""

MAX_OPCODES = 2_000_000
"""The most opcodes run (100,000 events pickle to 100,724). Each opcode makes at most one value, so this
and `MAX_STACK` bound what a crafted file of small opcodes costs: a 1.9 MiB file that keeps a million
sets on the stack was refused after 13 s, at a peak of 216 MiB (measured under tracemalloc)."""

MAX_STACK = 1_000_000
"""The most values on the stack at once, marks included."""

MAX_MEMO = 1_000_000
"""The most memo entries."""

MAX_DEPTH = 100
"""The deepest nesting of tuples accepted (a DataFrame's pickle nests a handful)."""

MAX_TUPLE_NODES = 100_000
"""The most items a tuple or frozenset holds, counted through the tuples inside it as often as each is
reached: hashing one (as a dict key) walks them all, so a tuple that holds one inner tuple twice, 100 deep,
would take 2**100 steps."""

_UNSET: Any = object()


@dataclass(frozen=True)
class Global:
    """A callable or class that the pickle names (``module.name``), never imported."""

    module: str
    name: str

    def __str__(self) -> str:
        return f"{self.module}.{self.name}"


@dataclass(eq=False)
class Call:
    """``function(*args)`` as the pickle asks for it (``REDUCE``, ``NEWOBJ``, ``OBJ``, ``INST``), not made;
    ``state`` is what ``BUILD`` would have passed to ``__setstate__``."""

    function: Any
    args: tuple[Any, ...]
    state: Any = field(default=_UNSET)

    @property
    def has_state(self) -> bool:
        return self.state is not _UNSET

    def named(self, *names: str) -> bool:
        """Whether the function is a `Global` spelled ``module.name`` as one of ``names``."""
        return isinstance(self.function, Global) and str(self.function) in names


class _Mark:
    """The stack marker of ``MARK``."""


_MARK = _Mark()

_LITERALS = {
    "INT", "BININT", "BININT1", "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT",
    "STRING", "BINSTRING", "SHORT_BINSTRING", "BINBYTES", "SHORT_BINBYTES", "BINBYTES8",
    "UNICODE", "BINUNICODE", "SHORT_BINUNICODE", "BINUNICODE8",
}  # fmt: skip
_CONSTANTS = {"NONE": None, "NEWTRUE": True, "NEWFALSE": False}
_IGNORED = {"PROTO", "FRAME"}


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.stack: list[Any] = []
        self.marks: list[int] = []
        self.memo: dict[int, Any] = {}
        # How deep each tuple and frozenset nests and how many items a walk through it meets (by id, the
        # object kept alive beside it): hashing one as a dict key recurses in C, and a million nested
        # tuples would overflow the stack.
        self.shapes: dict[int, tuple[Any, int, int]] = {}

    def fail(self, position: int, message: str) -> DatasetError:
        return DatasetError(self.path, f"malformed pickle at byte {position}: {message}")

    def pop(self, position: int) -> Any:
        if not self.stack or self.stack[-1] is _MARK:
            raise self.fail(position, "an opcode found fewer values on the stack than it takes")
        return self.stack.pop()

    def pop_mark(self, position: int) -> list[Any]:
        if not self.marks:
            raise self.fail(position, "an opcode expected a MARK that is not there")
        start = self.marks.pop()
        items = self.stack[start + 1 :]
        del self.stack[start:]
        return items

    def run(self, data: bytes) -> Any:
        for count, (opcode, arg, offset) in enumerate(pickletools.genops(io.BytesIO(data))):
            name, position = opcode.name, offset or 0
            if count >= MAX_OPCODES:
                raise self.fail(
                    position, f"more than {MAX_OPCODES} opcodes, more than an annotation index has"
                )
            if len(self.stack) > MAX_STACK:
                raise self.fail(position, f"more than {MAX_STACK} values on the stack at once")
            if name == "STOP":
                if len(self.stack) != 1:
                    raise self.fail(position, f"STOP with {len(self.stack)} values on the stack, expected 1")
                return self.stack[0]
            self.step(name, arg, position)
        raise DatasetError(self.path, "truncated pickle: no STOP opcode")

    def step(self, name: str, arg: Any, position: int) -> None:
        stack = self.stack
        if name in _IGNORED:
            return
        if name in _LITERALS:
            stack.append(arg)
        elif name in _CONSTANTS:
            stack.append(_CONSTANTS[name])
        elif name == "BYTEARRAY8":
            stack.append(bytes(arg))
        elif name == "MARK":
            self.marks.append(len(stack))
            stack.append(_MARK)
        elif name in ("EMPTY_LIST", "EMPTY_DICT", "EMPTY_TUPLE", "EMPTY_SET"):
            stack.append(
                {"EMPTY_LIST": list, "EMPTY_DICT": dict, "EMPTY_TUPLE": tuple, "EMPTY_SET": set}[name]()
            )
        elif name in ("TUPLE1", "TUPLE2", "TUPLE3"):
            count = int(name[-1])
            items = [self.pop(position) for _ in range(count)][::-1]
            stack.append(self.nested(tuple(items), position))
        elif name == "TUPLE":
            stack.append(self.nested(tuple(self.pop_mark(position)), position))
        elif name == "LIST":
            stack.append(list(self.pop_mark(position)))
        elif name == "DICT":
            stack.append(self.pairs(self.pop_mark(position), {}, position))
        elif name == "FROZENSET":
            items = self.pop_mark(position)
            stack.append(self.nested(frozenset(self.hashable(item, position) for item in items), position))
        elif name == "APPEND":
            value = self.pop(position)
            self.target(list, position).append(value)
        elif name == "APPENDS":
            values = self.pop_mark(position)
            self.target(list, position).extend(values)
        elif name == "SETITEM":
            value, key = self.pop(position), self.pop(position)
            self.pairs([key, value], self.target(dict, position), position)
        elif name == "SETITEMS":
            items = self.pop_mark(position)
            self.pairs(items, self.target(dict, position), position)
        elif name == "ADDITEMS":
            items = self.pop_mark(position)
            self.target(set, position).update(self.hashable(item, position) for item in items)
        elif name in ("PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"):
            if not stack:
                raise self.fail(position, f"{name} with an empty stack")
            if len(self.memo) >= MAX_MEMO:
                raise self.fail(position, f"more than {MAX_MEMO} memo entries")
            self.memo[len(self.memo) if name == "MEMOIZE" else int(arg)] = stack[-1]
        elif name in ("GET", "BINGET", "LONG_BINGET"):
            if int(arg) not in self.memo:
                raise self.fail(position, f"{name} of memo entry {arg}, which was never stored")
            stack.append(self.memo[int(arg)])
        elif name == "POP":
            self.pop(position)
        elif name == "POP_MARK":
            self.pop_mark(position)
        elif name == "DUP":
            stack.append(self.pop(position))
            stack.append(stack[-1])
        elif name == "GLOBAL":
            module, _, attribute = str(arg).partition(" ")
            stack.append(Global(module, attribute))
        elif name == "STACK_GLOBAL":
            attribute, module = self.pop(position), self.pop(position)
            if not isinstance(module, str) or not isinstance(attribute, str):
                raise self.fail(position, "STACK_GLOBAL needs a module and a name (two strings)")
            stack.append(Global(module, attribute))
        elif name == "REDUCE":
            args, function = self.pop(position), self.pop(position)
            stack.append(Call(function, self.arguments(args, position)))
        elif name == "NEWOBJ":
            args, cls = self.pop(position), self.pop(position)
            stack.append(Call(cls, self.arguments(args, position)))
        elif name == "NEWOBJ_EX":
            kwargs, args, cls = self.pop(position), self.pop(position), self.pop(position)
            if kwargs:
                raise self.fail(position, f"NEWOBJ_EX of {cls} with keyword arguments")
            stack.append(Call(cls, self.arguments(args, position)))
        elif name == "OBJ":
            items = self.pop_mark(position)
            if not items:
                raise self.fail(position, "OBJ without a class")
            stack.append(Call(items[0], tuple(items[1:])))
        elif name == "INST":
            module, _, attribute = str(arg).partition(" ")
            stack.append(Call(Global(module, attribute), tuple(self.pop_mark(position))))
        elif name == "BUILD":
            state, target = self.pop(position), self.pop(position)
            if not isinstance(target, Call):
                shown = target if isinstance(target, Global) else type(target).__name__
                raise self.fail(
                    position, f"BUILD sets the state of {shown}, which is not an object the file made"
                )
            if target.has_state:
                raise self.fail(position, f"a second BUILD on the same {target.function} object")
            target.state = state
            stack.append(target)
        else:  # PERSID, BINPERSID, EXT1/2/4, NEXT_BUFFER, READONLY_BUFFER: outside what a data file needs
            raise self.fail(position, f"opcode {name} is not allowed in a data file")

    def nested(self, container: tuple[Any, ...] | frozenset[Any], position: int) -> Any:
        """``container``, refused when it nests more than `MAX_DEPTH` tuples or frozensets deep, or when a
        walk through it meets more than `MAX_TUPLE_NODES` items."""
        inner = [self.shapes.get(id(item), (None, 0, 1)) for item in container]
        depth = 1 + max((shape[1] for shape in inner), default=0)
        if depth > MAX_DEPTH:
            raise self.fail(position, f"tuples nested more than {MAX_DEPTH} deep")
        nodes = 1 + sum(shape[2] for shape in inner)
        if nodes > MAX_TUPLE_NODES:
            raise self.fail(
                position,
                f"a tuple that holds more than {MAX_TUPLE_NODES} items, counting shared inner tuples each time",
            )
        self.shapes[id(container)] = (container, depth, nodes)
        return container

    def target(self, kind: type, position: int) -> Any:
        if not self.stack or not isinstance(self.stack[-1], kind):
            found = type(self.stack[-1]).__name__ if self.stack else "nothing"
            raise self.fail(position, f"expected a {kind.__name__} to add items to, found {found}")
        return self.stack[-1]

    def arguments(self, args: Any, position: int) -> tuple[Any, ...]:
        if not isinstance(args, tuple):
            raise self.fail(position, f"a call's arguments must be a tuple, got {type(args).__name__}")
        return args

    def hashable(self, key: Any, position: int) -> Any:
        try:
            hash(key)
        except TypeError:
            raise self.fail(position, f"a {type(key).__name__} cannot be a dict key or set item") from None
        except RecursionError:
            raise self.fail(position, "a dict key or set item nested too deep to compare") from None
        return key

    def pairs(self, items: list[Any], into: dict[Any, Any], position: int) -> dict[Any, Any]:
        if len(items) % 2:
            raise self.fail(position, "a dict needs key-value pairs, got an odd number of items")
        for key, value in zip(items[::2], items[1::2]):
            into[self.hashable(key, position)] = value
        return into


def _shown(error: BaseException, limit: int = 200) -> str:
    """An error's message, cut to ``limit`` characters (a crafted argument can be megabytes long)."""
    text = str(error)
    return text if len(text) <= limit else text[:limit] + "..."


def read_pickle_tree(path: Path) -> Any:
    """The value pickled in ``path`` as plain values (``int``, ``float``, ``str``, ``bytes``, ``tuple``,
    ``list``, ``dict``, ``set``), `Global` and `Call` nodes; nothing is imported or called.
    `DatasetError` names the path and what is wrong."""
    try:
        size = path.stat().st_size
    except OSError as error:
        raise DatasetError(path, f"unreadable ({error.strerror})") from None
    if size > MAX_BYTES:
        raise DatasetError(path, f"{size} bytes is more than an annotation index holds (at most {MAX_BYTES})")
    data = path.read_bytes()
    try:
        return _Reader(path).run(data)
    except DatasetError:
        raise
    except (ValueError, UnicodeDecodeError, TypeError, OverflowError) as error:
        # genops' own complaints: an unknown opcode, a truncated argument, a bad string encoding, a decimal
        # integer of more digits than Python converts.
        raise DatasetError(path, f"unreadable pickle ({_shown(error)})") from None
    except RecursionError:
        raise DatasetError(path, "unreadable pickle (values nested too deep)") from None
