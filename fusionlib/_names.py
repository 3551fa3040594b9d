"""Named modalities: ``input_dims={"video": 256, "trajectory": 26}`` and calls by name.

A fusion declared with a mapping keeps its sizes as the tuple ``input_dims`` (the mapping's order, which
is the order of positional calls, of the weights and of ``present``'s columns) and the names as
``input_names``. A call may then pass one mapping or keywords; it is put in the declared order before
anything else runs, so the output does not depend on the mapping's order. An unknown name is an error
naming it and the declared ones; a missing one is an error, or, for a fusion built with
``missing_inputs=True``, exactly an absent input (``None``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from ._validation import describe_mask

__all__ = ["RESERVED_NAMES", "call_inputs", "labels", "ordered_inputs", "ordered_present", "split_input_dims"]

RESERVED_NAMES = frozenset({"present", "self"})
"""Names a modality cannot take: the call's own keywords, and ``self``, which a keyword call could not
pass (``forward(self, ...)`` takes it first)."""


def split_input_dims(owner: str, input_dims: Any) -> tuple[tuple[str, ...] | None, Any]:
    """``(names, sizes)`` of a declaration: a mapping gives its keys, in its order, and its values;
    anything else has no names and is returned as it is (the size checks come after)."""
    if not isinstance(input_dims, Mapping):
        return None, input_dims
    names = tuple(input_dims)
    for name in names:
        if not isinstance(name, str) or not name:
            raise TypeError(
                f"{owner}: the names of input_dims must be non-empty strings, got {name!r} "
                f"in input_dims={dict(input_dims)!r}"
            )
        if name in RESERVED_NAMES:
            raise ValueError(
                f"{owner}: {name!r} cannot name a modality (the call itself takes an argument of that name), "
                f"got input_dims={dict(input_dims)!r}"
            )
    return names, tuple(input_dims.values())


def call_inputs(owner: str, inputs: tuple[Any, ...], named: dict[str, Any]) -> tuple[Any, ...]:
    """A call's inputs as one tuple: the positional ones, or its keywords as one mapping (never both)."""
    if not named:
        return inputs
    if inputs:
        raise TypeError(
            f"{owner}: pass the inputs by position or by name, not both; got {len(inputs)} by position "
            f"and {sorted(named)} by name"
        )
    return (named,)


def ordered_inputs(
    owner: str, names: tuple[str, ...] | None, given: Mapping[str, Any], *, missing_inputs: bool
) -> tuple[Any, ...]:
    """The inputs of a call by name, in the declared order; a name the call leaves out is ``None``
    (absent) when the fusion takes absent inputs, else an error."""
    if names is None:
        raise TypeError(
            f"{owner}: inputs by name need the modalities declared by name, e.g. "
            f"input_dims={{'video': 256, 'trajectory': 26}}; this fusion was built with sizes only, "
            f"got names {sorted(map(str, given))}"
        )
    if len(given) == len(names) and all(name in given for name in names):
        # The commonest call, every name once: as many keys as names, each found, leaves no unknown one.
        # Membership first, never an index of a name the mapping may lack: a defaultdict would add it.
        return tuple([given[name] for name in names])
    unknown = [key for key in given if key not in names]
    if unknown:
        raise ValueError(
            f"{owner}: unknown input {_listed(unknown)}; the declared inputs are {_listed(names)}"
        )
    missing = [name for name in names if name not in given]
    if missing and not missing_inputs:
        raise ValueError(
            f"{owner}: missing input {_listed(missing)} (declared: {_listed(names)}); an absent input "
            "needs the fusion built with missing_inputs=True, and is then left out or passed as None"
        )
    return tuple(given.get(name) for name in names)


def ordered_present(owner: str, names: tuple[str, ...] | None, present: Mapping[str, Any]) -> Tensor:
    """``present`` given per name, ``{name: bool (*,)}``, as the ``(*, n)`` mask of the declared order;
    a declared name it leaves out is present in every sample (its input may still be ``None``)."""
    if names is None:
        raise TypeError(
            f"{owner}: present given by name needs the modalities declared by name (input_dims as a "
            f"mapping); got names {sorted(map(str, present))}"
        )
    unknown = [key for key in present if key not in names]
    if unknown:
        raise ValueError(
            f"{owner}: present names unknown input {_listed(unknown)}; the declared inputs are {_listed(names)}"
        )
    for name, mask in present.items():
        if not isinstance(mask, Tensor) or mask.dtype != torch.bool:
            described = describe_mask(f"present[{name!r}]", mask)
            raise TypeError(
                f"{owner}: present[{name!r}] must be a bool tensor of shape (*,), got {described}"
            )
    masks = list(present.values())
    if not masks:
        raise ValueError(f"{owner}: present is an empty mapping; leave it out when every input is present")
    try:
        shape = torch.broadcast_shapes(*(mask.shape for mask in masks))
    except RuntimeError:
        shapes = {name: tuple(mask.shape) for name, mask in present.items()}
        raise ValueError(
            f"{owner}: the masks of present must broadcast together, got shapes {shapes}"
        ) from None
    everywhere = masks[0].new_ones(())
    columns = [present.get(name, everywhere).expand(shape) for name in names]
    return torch.stack(columns, dim=-1)


def labels(names: Sequence[str] | None, count: int) -> list[str]:
    """How errors name each input: ``input 'video'`` where it has a name, else ``input 0``."""
    if names is None:
        return [f"input {index}" for index in range(count)]
    return [f"input {name!r}" for name in names]


def _listed(names: Sequence[Any]) -> str:
    return ", ".join(repr(name) for name in names)
