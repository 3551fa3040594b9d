"""Hypothesis strategies for fusion configurations and matching inputs.

A property test of a model that embeds a fusion takes a few lines:

```python
from hypothesis import given, strategies as st
from fusionlib.testing import fusion_configs, fusion_inputs
import fusionlib as fl

@given(st.data(), fusion_configs(names=["block", "mlb"]))
def test_output_shape(data, config):
    fusion = fl.create(**config).eval()
    inputs = data.draw(fusion_inputs(fusion))
    assert fusion(*inputs).shape[-1] == config["output_dim"]
```
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from hypothesis import assume
from hypothesis import strategies as st
from torch import Tensor, nn

from .. import Fusion, create, get_fusion_class, list_fusions, registered_name
from .._names import RESERVED_NAMES
from ._inputs import make_inputs

__all__ = [
    "broadcastable_shapes",
    "fusion_configs",
    "fusion_hyperparameters",
    "fusion_inputs",
    "fusions",
    "input_dims",
]

Draw = Callable[[st.SearchStrategy[Any]], Any]


def _declared_hyperparameters(draw: Draw, cls: type[Fusion], dims: tuple[int, ...]) -> dict[str, Any]:
    """One of each declared option's ``examples``; ``shared`` only for equal dims; valid together."""
    hp = {}
    for name, option in cls.options.items():
        if name == "shared" and len(set(dims)) != 1:
            hp[name] = False
        else:
            hp[name] = draw(st.sampled_from(option.examples)) if option.examples else option.default
    try:
        cls.resolve_hyperparameters(dims, cls.required_output_dim(dims) or 1, **hp)
    except ValueError:
        assume(False)  # a combination the fusion refuses (chunks > mm_dim, say): draw another
    return hp


def input_dims(
    *, min_inputs: int = 2, max_inputs: int = 3, max_dim: int = 12
) -> st.SearchStrategy[tuple[int, ...]]:
    """Tuples of ``min_inputs``..``max_inputs`` feature sizes in ``[1, max_dim]`` (equal ones now and then)."""
    return _input_dims(min_inputs, max_inputs, max_dim)


@st.composite
def _input_dims(draw: Draw, min_inputs: int, max_inputs: int, max_dim: int) -> tuple[int, ...]:
    count = draw(st.integers(min_inputs, max_inputs))
    if draw(st.integers(0, 4)) == 0:
        return (draw(st.integers(1, max_dim)),) * count
    return tuple(draw(st.lists(st.integers(1, max_dim), min_size=count, max_size=count)))


def broadcastable_shapes(
    count: int, *, max_dims: int = 3, max_side: int = 3
) -> st.SearchStrategy[list[tuple[int, ...]]]:
    """Lists of ``count`` leading shapes of 0..``max_dims`` dims that broadcast together (some dims 1 or
    dropped)."""
    return _broadcastable_shapes(count, max_dims, max_side)


@st.composite
def _broadcastable_shapes(draw: Draw, count: int, max_dims: int, max_side: int) -> list[tuple[int, ...]]:
    full = draw(st.lists(st.integers(1, max_side), max_size=max_dims))
    shapes = []
    for _ in range(count):
        kept = full[draw(st.integers(0, len(full))) :]
        shapes.append(tuple(1 if draw(st.integers(0, 3)) == 0 else side for side in kept))
    return shapes


HyperparameterDraws = dict[str, Callable[[Draw, tuple[int, ...]], dict[str, Any]]]


def fusion_hyperparameters(
    name: str, input_dims: Sequence[int], *, hyperparameters: HyperparameterDraws | None = None
) -> st.SearchStrategy[dict[str, Any]]:
    """Small hyperparameters of the fusion ``name`` that are valid for the given ``input_dims``.

    Drawn from the fusion's declared options (`fusionlib.options`: each option's ``examples``), so a
    registered fusion of your own is covered with nothing else to write; ``shared=True`` is drawn only
    for equal dims, and combinations the fusion refuses are drawn again. ``hyperparameters`` replaces
    the draw by registry name: ``{name: (draw, input_dims) -> dict}``. A fusion without declared
    options gets ``{}``, its defaults. ``ValueError`` if the fusion cannot take ``len(input_dims)`` inputs.
    """
    cls = get_fusion_class(name)
    dims = tuple(int(d) for d in input_dims)
    limit = getattr(cls, "max_inputs", None)
    if limit is not None and len(dims) > limit:
        raise ValueError(
            f"fusion_hyperparameters: {name!r} fuses at most {limit} inputs, got input_dims={list(dims)}"
        )
    table = hyperparameters or {}
    draws = table.get(registered_name(cls)) or table.get(name)
    if draws is not None:
        return _drawn_hyperparameters(draws, dims)
    if not getattr(cls, "options", None):
        return st.just({})
    return _drawn_hyperparameters(lambda draw, d: _declared_hyperparameters(draw, cls, d), dims)


@st.composite
def _drawn_hyperparameters(
    draw: Draw, draws: Callable[[Draw, tuple[int, ...]], dict[str, Any]], dims: tuple[int, ...]
) -> dict[str, Any]:
    return draws(draw, dims)


def fusion_configs(
    *,
    names: Sequence[str] | None = None,
    max_dim: int = 12,
    max_inputs: int = 3,
    input_dims: Sequence[int] | Mapping[str, int] | None = None,
    output_dim: int | None = None,
    hyperparameters: HyperparameterDraws | None = None,
    named: bool | None = False,
) -> st.SearchStrategy[dict[str, Any]]:
    """Config dicts for ``fusionlib.create(**config)``: a registered name, sizes and small hyperparameters.

    Args:
        names: the fusions to draw from (default: every registered one).
        max_dim: the largest drawn feature size.
        max_inputs: the most inputs drawn (binary fusions get two).
        input_dims: fix the input sizes (a model's): only the fusions that take that many inputs are
            drawn, with hyperparameters valid for those sizes (see `fusion_hyperparameters`). A mapping
            fixes the inputs' names too.
        output_dim: fix the output size.
        hyperparameters: draws to use instead of the declared options' by registry name.
        named: ``True``: the inputs are declared by name (``input_dims`` a dict of drawn modality names);
            ``None``: by name or not, drawn; ``False``: sizes only. A mapping ``input_dims`` keeps its names.
    """
    fixed_names = tuple(input_dims) if isinstance(input_dims, Mapping) else None
    if isinstance(input_dims, Mapping):
        input_dims = tuple(input_dims.values())
    fixed = None if input_dims is None else tuple(int(d) for d in input_dims)
    pool = sorted(names) if names is not None else list_fusions()
    if fixed is not None:
        fits = [
            n for n in pool if (getattr(get_fusion_class(n), "max_inputs", None) or len(fixed)) >= len(fixed)
        ]
        if not fits:
            raise ValueError(
                f"fusion_configs: none of {pool} takes {len(fixed)} inputs (input_dims={list(fixed)})"
            )
        pool = fits
    config = _fusion_configs(pool, max_dim, max_inputs, fixed, output_dim, hyperparameters)
    if fixed_names is not None:
        return config.map(lambda drawn: {**drawn, "input_dims": dict(zip(fixed_names, drawn["input_dims"]))})
    if named is False:
        return config
    return _named_configs(config, named)


MODALITY_NAMES = st.from_regex(r"[a-z][a-z0-9_]{0,9}", fullmatch=True).filter(
    lambda name: name not in RESERVED_NAMES
)
"""Names a modality can take (identifiers, so that a call by keyword works too)."""


@st.composite
def _named_configs(
    draw: Draw, configs: st.SearchStrategy[dict[str, Any]], named: bool | None
) -> dict[str, Any]:
    config = draw(configs)
    if named is None and not draw(st.booleans()):
        return config
    dims = config["input_dims"]
    modalities = draw(st.lists(MODALITY_NAMES, min_size=len(dims), max_size=len(dims), unique=True))
    return {**config, "input_dims": dict(zip(modalities, dims))}


@st.composite
def _fusion_configs(
    draw: Draw,
    pool: list[str],
    max_dim: int,
    max_inputs: int,
    fixed: tuple[int, ...] | None,
    output_dim: int | None,
    hyperparameters: HyperparameterDraws | None,
) -> dict[str, Any]:
    name = draw(st.sampled_from(pool))
    if fixed is None:
        limit = getattr(get_fusion_class(name), "max_inputs", None) or max_inputs
        dims = draw(_input_dims(2, min(limit, max_inputs), max_dim))
    else:
        dims = fixed
    hp = draw(fusion_hyperparameters(name, dims, hyperparameters=hyperparameters))
    required = getattr(get_fusion_class(name), "required_output_dim", lambda _: None)(dims)
    if required is not None and output_dim is not None and required != output_dim:
        assume(False)  # this fusion's output size is fixed by its inputs, and it is not output_dim
    out = required or (output_dim if output_dim is not None else draw(st.integers(1, max_dim)))
    return {"name": name, "input_dims": list(dims), "output_dim": out, **hp}


def fusions(**config_options: Any) -> st.SearchStrategy[Fusion]:
    """Fusions built from `fusion_configs` (same options)."""
    return fusion_configs(**config_options).map(lambda config: create(**config))


def fusion_inputs(
    fusion: nn.Module, *, dtype: torch.dtype = torch.float32, max_dims: int = 3
) -> st.SearchStrategy[list[Tensor]]:
    """Lists of standard-normal inputs for ``fusion`` with broadcastable leading shapes of 0..``max_dims``
    dims."""
    return _fusion_inputs(fusion, dtype, max_dims)


@st.composite
def _fusion_inputs(draw: Draw, fusion: nn.Module, dtype: torch.dtype, max_dims: int) -> list[Tensor]:
    shapes = draw(_broadcastable_shapes(len(fusion.input_dims), max_dims, 3))  # type: ignore[arg-type]
    return make_inputs(fusion, shapes, dtype=dtype, seed=draw(st.integers(0, 2**31 - 1)))
