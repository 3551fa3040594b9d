"""The registry of fusions by name: ``register``, ``create``, ``get_fusion_class``, ``list_fusions``."""

from __future__ import annotations

import difflib
import fnmatch
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from ._base import Fusion
from ._declaration import constructor_options, renamed_options

__all__ = [
    "create",
    "get_fusion_class",
    "list_fusions",
    "options_for",
    "register",
    "registered_classes",
    "registered_name",
    "unregister",
]

FusionType = TypeVar("FusionType", bound=type[Fusion])

_CLASSES: dict[str, type[Fusion]] = {}  # canonical name -> class
_ALIASES: dict[str, str] = {}  # every accepted normalised name (canonical ones included) -> canonical


def normalize_name(name: str) -> str:
    """Lower-case, with ``-`` and spaces read as ``_``: ``"Block-Tucker"`` -> ``"block_tucker"``."""
    if not isinstance(name, str):
        raise TypeError(f"fusion name must be a str, got {name!r} (type {type(name).__name__})")
    return name.strip().lower().replace("-", "_").replace(" ", "_")


def register(name: str, *, aliases: Iterable[str] = ()) -> Callable[[FusionType], FusionType]:
    """Class decorator adding a `Fusion` subclass to the registry under ``name``, ``aliases`` and its class
    name (``"BlockTucker"`` reaches ``block_tucker``; the class name is skipped where another fusion
    has it).

    Names are normalised (`normalize_name`) before the duplicate check, so ``"My-Fusion"`` and
    ``"my_fusion"`` collide: a name held by another fusion raises ``ValueError``. Registering the same
    class under the same name again is allowed, and so is a class of the same module and qualified name
    (a notebook cell run twice): the new definition replaces the old.
    """
    canonical = normalize_name(name)
    accepted = [canonical, *(normalize_name(alias) for alias in aliases)]

    def decorator(cls: FusionType) -> FusionType:
        if not (isinstance(cls, type) and issubclass(cls, Fusion)):
            raise TypeError(f"register({name!r}): expected a fusionlib.Fusion subclass, got {cls!r}")
        previous = _CLASSES.get(canonical)
        if previous is not None and _same_definition(previous, cls):
            unregister(canonical)  # a re-run of the same definition replaces it
        taken = sorted({n for n in accepted if n in _ALIASES})
        if taken or len(set(accepted)) != len(accepted):
            owners = {n: _CLASSES[_ALIASES[n]].__qualname__ for n in taken}
            raise ValueError(f"register({name!r}): names already registered: {owners or accepted}")
        class_name = normalize_name(cls.__name__)
        if class_name not in _ALIASES and class_name not in accepted:
            accepted.append(class_name)
        _CLASSES[canonical] = cls
        cls.registry_name = canonical  # what its config() names (the base cannot import the registry)
        for accepted_name in accepted:
            _ALIASES[accepted_name] = canonical
        return cls

    return decorator


def _same_definition(registered: type, cls: type) -> bool:
    return registered is cls or (
        registered.__module__ == cls.__module__ and registered.__qualname__ == cls.__qualname__
    )


def unregister(name: str) -> None:
    """Remove a fusion and its aliases from the registry (for tests and notebooks)."""
    canonical = _ALIASES.get(normalize_name(name))
    if canonical is None:
        raise ValueError(_unknown_message(name))
    cls = _CLASSES.pop(canonical)
    if vars(cls).get("registry_name") == canonical:
        del cls.registry_name
    for alias in [a for a, c in _ALIASES.items() if c == canonical]:
        del _ALIASES[alias]


def list_fusions(pattern: str | None = None, *, include_aliases: bool = False) -> list[str]:
    """The registered names, sorted; with ``include_aliases`` every accepted name. ``pattern``, a shell-style
    wildcard (``"*block*"``, ``"m?b"``), keeps the names it matches, case-insensitively."""
    names = sorted(_ALIASES if include_aliases else _CLASSES)
    if pattern is None:
        return names
    if not isinstance(pattern, str):
        raise TypeError(
            f"list_fusions: pattern must be a string such as '*block*', got {type(pattern).__name__}"
        )
    return [name for name in names if fnmatch.fnmatchcase(name, pattern.lower())]


def registered_classes() -> list[type[Fusion]]:
    """Every registered fusion class, in the order of their registry names."""
    return [_CLASSES[name] for name in sorted(_CLASSES)]


def get_fusion_class(name: str | type[Fusion]) -> type[Fusion]:
    """The class registered under ``name`` (or an alias); a class passes through unchanged."""
    if isinstance(name, type):
        return name
    canonical = _ALIASES.get(normalize_name(name))
    if canonical is None:
        raise ValueError(_unknown_message(name))
    return _CLASSES[canonical]


def registered_name(cls: type[Fusion]) -> str:
    """The canonical registry name of ``cls``; ``ValueError`` if it is not registered."""
    for canonical, registered in _CLASSES.items():
        if registered is cls:
            return canonical
    raise ValueError(
        f"{cls.__qualname__} is not registered; decorate it with @fusionlib.register(name) "
        "to give it a config() that fusionlib.create can rebuild"
    )


def create(name: str | type[Fusion] | Fusion | None = None, *args: Any, **kwargs: Any) -> Fusion:
    """Build the fusion registered under ``name`` (a registry name, an alias or a class name).

    ``create(**fusion.config())`` rebuilds a fusion; a class is instantiated directly and an instance
    passes through unchanged (with no arguments).
    """
    if name is None:
        if "type" in kwargs:
            raise TypeError(
                f"create: the fusion is named by name=, got type={kwargs['type']!r} (the key of "
                "block.bootstrap.pytorch and MMF configs, whose defaults differ from fusionlib's): build "
                "such a config with fl.create(**fusionlib.interop.fusion_config(config)), or pass "
                f"name={kwargs['type']!r}"
            )
        raise TypeError(f"create: missing the fusion's name, one of {', '.join(list_fusions())}")
    if isinstance(name, Fusion):
        if args or kwargs:
            raise TypeError("create: a fusion instance passes through and takes no arguments")
        return name
    return get_fusion_class(name)(*args, **kwargs)


def options_for(fusion: str | type[Fusion], options: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``options`` that ``fusion`` takes, for one configuration shared by several fusions.

    ``fl.create(name, dims, out, **fl.options_for(name, config))`` builds any fusion from a config of
    options for all of them: an entry that another registered fusion takes (or took, under a former
    name) is left out for this one. An entry that no registered fusion takes is a typo, not an option
    of another fusion: ``TypeError``, naming it and the closest option. ``name`` is create's own and is
    left out too.
    """
    cls = get_fusion_class(fusion)
    known: set[str] = set()
    for registered in [*_CLASSES.values(), cls]:
        known |= set(constructor_options(registered)[0]) | renamed_options(registered)
    unknown = [key for key in options if key not in known and key != "name"]
    if unknown:
        hints = []
        for key in unknown:
            close = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.6)
            hints.append(f"{key!r} (did you mean {close[0]!r}?)" if close else repr(key))
        raise TypeError(f"options_for({cls.__name__}): no registered fusion takes {', '.join(hints)}")
    takes = set(constructor_options(cls)[0]) | renamed_options(cls)
    return {key: value for key, value in options.items() if key in takes}


def _unknown_message(name: object) -> str:
    """The registered names (not every alias), and the closest ones: an alias that is close counts for
    the name it stands for."""
    close = difflib.get_close_matches(normalize_name(str(name)), list(_ALIASES), n=6, cutoff=0.5)
    meant = list(dict.fromkeys(_ALIASES[alias] for alias in close))[:3]
    hint = f"; did you mean {', '.join(repr(c) for c in meant)}?" if meant else ""
    return f"unknown fusion {name!r}; choose one of {', '.join(list_fusions())}{hint}"
