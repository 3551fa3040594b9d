"""The registry of fusions by name: ``register``, ``create``, ``get_fusion_class``, ``list_fusions``."""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from torch import nn

__all__ = ["create", "get_fusion_class", "list_fusions", "register", "registered_name", "unregister"]

ModuleType = TypeVar("ModuleType", bound=type[nn.Module])

_CLASSES: dict[str, type[nn.Module]] = {}  # canonical name -> class
_ALIASES: dict[str, str] = {}  # every accepted normalised name (canonical ones included) -> canonical


def normalize_name(name: str) -> str:
    """Lower-case, with ``-`` and spaces read as ``_``: ``"Block-Tucker"`` -> ``"block_tucker"``."""
    if not isinstance(name, str):
        raise TypeError(f"fusion name must be a str, got {name!r} (type {type(name).__name__})")
    return name.strip().lower().replace("-", "_").replace(" ", "_")


def register(name: str, *, aliases: Iterable[str] = ()) -> Callable[[ModuleType], ModuleType]:
    """Class decorator adding a fusion to the registry under ``name`` and ``aliases``.

    Names are normalised (`normalize_name`) before the duplicate check, so ``"My-Fusion"`` and
    ``"my_fusion"`` collide. A duplicate raises ``ValueError``.
    """
    canonical = normalize_name(name)
    accepted = [canonical, *(normalize_name(alias) for alias in aliases)]

    def decorator(cls: ModuleType) -> ModuleType:
        if not (isinstance(cls, type) and issubclass(cls, nn.Module)):
            raise TypeError(f"register({name!r}): expected an nn.Module subclass, got {cls!r}")
        taken = sorted({n for n in accepted if n in _ALIASES})
        if taken or len(set(accepted)) != len(accepted):
            owners = {n: _CLASSES[_ALIASES[n]].__qualname__ for n in taken}
            raise ValueError(f"register({name!r}): names already registered: {owners or accepted}")
        _CLASSES[canonical] = cls
        for accepted_name in accepted:
            _ALIASES[accepted_name] = canonical
        return cls

    return decorator


def unregister(name: str) -> None:
    """Remove a fusion and its aliases from the registry (for tests and notebooks)."""
    canonical = _ALIASES.get(normalize_name(name))
    if canonical is None:
        raise ValueError(_unknown_message(name))
    del _CLASSES[canonical]
    for alias in [a for a, c in _ALIASES.items() if c == canonical]:
        del _ALIASES[alias]


def list_fusions(*, include_aliases: bool = False) -> list[str]:
    """The registered names, sorted; with ``include_aliases`` every accepted name."""
    return sorted(_ALIASES if include_aliases else _CLASSES)


def get_fusion_class(name: str | type[nn.Module]) -> type[nn.Module]:
    """The class registered under ``name`` (or an alias); a class passes through unchanged."""
    if isinstance(name, type):
        return name
    canonical = _ALIASES.get(normalize_name(name))
    if canonical is None:
        raise ValueError(_unknown_message(name))
    return _CLASSES[canonical]


def registered_name(cls: type[nn.Module]) -> str:
    """The canonical registry name of ``cls``; ``ValueError`` if it is not registered."""
    for canonical, registered in _CLASSES.items():
        if registered is cls:
            return canonical
    raise ValueError(
        f"{cls.__qualname__} is not registered; decorate it with @fusionlib.register(name) "
        "to give it a config() that fusionlib.create can rebuild"
    )


def create(name: str | type[nn.Module] | nn.Module, *args: Any, **kwargs: Any) -> nn.Module:
    """Build the fusion registered under ``name`` with the given arguments.

    ``create(**fusion.config())`` rebuilds a fusion; a class is instantiated directly and an instance
    passes through unchanged (with no arguments).
    """
    if isinstance(name, nn.Module):
        if args or kwargs:
            raise TypeError("create: an nn.Module instance passes through and takes no arguments")
        return name
    return get_fusion_class(name)(*args, **kwargs)


def _unknown_message(name: object) -> str:
    choices = list_fusions(include_aliases=True)
    close = difflib.get_close_matches(normalize_name(str(name)), choices, n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
    return f"unknown fusion {name!r}; choose one of {', '.join(choices)}{hint}"
