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

from collections.abc import Callable, Sequence
from typing import Any

import torch
from hypothesis import strategies as st
from torch import Tensor, nn

from .._registry import create, get_fusion_class, list_fusions
from ._inputs import make_inputs

__all__ = [
    "HYPERPARAMETERS",
    "broadcastable_shapes",
    "fusion_configs",
    "fusion_inputs",
    "fusions",
    "input_dims",
]

Draw = Callable[[st.SearchStrategy[Any]], Any]

_DROPOUTS = st.sampled_from([0.0, 0.1])


def _block(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    mm_dim = draw(st.integers(1, 24))
    return {
        "mm_dim": mm_dim,
        "chunks": draw(st.integers(1, min(mm_dim, 6))),
        "rank": draw(st.integers(1, 4)),
        "shared": len(set(dims)) == 1 and draw(st.booleans()),
        "normalize": draw(st.booleans()),
        "pos_norm": draw(st.sampled_from(["before_cat", "after_cat"])),
        "dropout_input": draw(_DROPOUTS),
    }


def _block_tucker(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    hp = _block(draw, dims)
    del hp["rank"]
    return hp


def _mutan(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    return {
        "mm_dim": draw(st.integers(1, 24)),
        "rank": draw(st.integers(1, 4)),
        "shared": len(set(dims)) == 1 and draw(st.booleans()),
        "normalize": draw(st.booleans()),
    }


def _tucker(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    return {
        "mm_dim": draw(st.integers(1, 12)),
        "shared": len(set(dims)) == 1 and draw(st.booleans()),
        "normalize": draw(st.booleans()),
    }


def _elementwise(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    return {
        "mm_dim": draw(st.integers(1, 24)),
        "activ_input": draw(st.sampled_from(["relu", "tanh", None])),
        "normalize": draw(st.booleans()),
        "dropout_pre_lin": draw(_DROPOUTS),
    }


def _mfb(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    hp = _elementwise(draw, dims)
    hp["factor"] = draw(st.integers(1, 4))
    hp["dropout_pre_norm"] = hp.pop("dropout_pre_lin")
    return hp


def _mfh(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    hp = _elementwise(draw, dims)
    hp.update(factor=draw(st.integers(1, 3)), order=draw(st.integers(1, 3)))
    return hp


def _mcb(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    return {"mm_dim": draw(st.integers(2, 64)), "normalize": draw(st.booleans())}


def _cat_mlp(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    return {
        "dimensions": draw(st.lists(st.integers(1, 16), max_size=2)),
        "activation": draw(st.sampled_from(["relu", "tanh", "gelu"])),
        "dropout": draw(_DROPOUTS),
    }


def _bilinear(draw: Draw, dims: tuple[int, ...]) -> dict[str, Any]:
    return {"bias": draw(st.booleans()), "dropout_input": draw(_DROPOUTS)}


#: Small hyperparameter draws for the built-in fusions, keyed by registry name: ``(draw, input_dims) -> dict``.
HYPERPARAMETERS: dict[str, Callable[[Draw, tuple[int, ...]], dict[str, Any]]] = {
    "bilinear": _bilinear,
    "block": _block,
    "block_tucker": _block_tucker,
    "cat_mlp": _cat_mlp,
    "linear_sum": _elementwise,
    "mcb": _mcb,
    "mfb": _mfb,
    "mfh": _mfh,
    "mlb": _elementwise,
    "mutan": _mutan,
    "tucker": _tucker,
}


@st.composite
def input_dims(draw: Draw, *, min_inputs: int = 2, max_inputs: int = 3, max_dim: int = 12) -> tuple[int, ...]:
    """A tuple of ``min_inputs``..``max_inputs`` feature sizes in ``[1, max_dim]`` (equal ones now and then)."""
    count = draw(st.integers(min_inputs, max_inputs))
    if draw(st.integers(0, 4)) == 0:
        return (draw(st.integers(1, max_dim)),) * count
    return tuple(draw(st.lists(st.integers(1, max_dim), min_size=count, max_size=count)))


@st.composite
def broadcastable_shapes(
    draw: Draw, count: int, *, max_dims: int = 3, max_side: int = 3
) -> list[tuple[int, ...]]:
    """``count`` leading shapes of 0..``max_dims`` dims that broadcast together (some dims 1 or dropped)."""
    full = draw(st.lists(st.integers(1, max_side), max_size=max_dims))
    shapes = []
    for _ in range(count):
        kept = full[draw(st.integers(0, len(full))) :]
        shapes.append(tuple(1 if draw(st.integers(0, 3)) == 0 else side for side in kept))
    return shapes


@st.composite
def fusion_configs(
    draw: Draw,
    *,
    names: Sequence[str] | None = None,
    max_dim: int = 12,
    max_inputs: int = 3,
    hyperparameters: dict[str, Callable[[Draw, tuple[int, ...]], dict[str, Any]]] | None = None,
) -> dict[str, Any]:
    """A config dict for ``fusionlib.create(**config)``: a registered name, sizes and small hyperparameters.

    ``hyperparameters`` adds or overrides draws for names (a user's fusion); a name with no draw keeps
    its defaults.
    """
    table = {**HYPERPARAMETERS, **(hyperparameters or {})}
    name = draw(st.sampled_from(sorted(names) if names is not None else list_fusions()))
    cls = get_fusion_class(name)
    limit = getattr(cls, "max_inputs", None) or max_inputs
    dims = draw(input_dims(max_inputs=min(limit, max_inputs), max_dim=max_dim))
    hp = table[name](draw, dims) if name in table else {}
    return {"name": name, "input_dims": list(dims), "output_dim": draw(st.integers(1, max_dim)), **hp}


def fusions(**config_options: Any) -> st.SearchStrategy[nn.Module]:
    """Fusions built from `fusion_configs` (same options)."""
    return fusion_configs(**config_options).map(lambda config: create(**config))


@st.composite
def fusion_inputs(
    draw: Draw, fusion: nn.Module, *, dtype: torch.dtype = torch.float32, max_dims: int = 3
) -> list[Tensor]:
    """Standard-normal inputs for ``fusion`` with broadcastable leading shapes of 0..``max_dims`` dims."""
    shapes = draw(broadcastable_shapes(len(fusion.input_dims), max_dims=max_dims))  # type: ignore[arg-type]
    return make_inputs(fusion, shapes, dtype=dtype, seed=draw(st.integers(0, 2**31 - 1)))
