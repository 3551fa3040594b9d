"""The reference fusions' forward passes and state dicts, re-implemented from their description.

Nothing here is copied from block.bootstrap.pytorch, MMF or ConfigILM, and nothing calls fusionlib's
layouts: the forward passes follow the surveyed description of each class (``fusion_landscape.md``
§1.3 and the state-dict table of §1.6) on 2-D ``(batch, dim)`` inputs, with a state dict keyed as those
classes register their modules. Dropouts sit where the references put them, so a seeded train-mode
pass can be compared too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import Tensor
from torch.nn import functional as F

from fusionlib.interop.options import reference_chunk_sizes

State = dict[str, Tensor]

_DROPOUTS = {"dropout_input": 0.0, "dropout_pre_lin": 0.0, "dropout_output": 0.0}
_ELEMENTWISE = {
    "mm_dim": 1200,
    "activ_input": "relu",
    "activ_output": "relu",
    "normalize": False,
    **_DROPOUTS,
}
# The keyword defaults of block.bootstrap.pytorch's constructors (fusion_landscape.md, section 1.3).
BLOCK_DEFAULTS: dict[str, dict[str, Any]] = {
    "block": {"mm_dim": 1600, "chunks": 20, "rank": 15, "shared": False, "pos_norm": "before_cat", **_DROPOUTS},
    "block_tucker": {"mm_dim": 1600, "chunks": 20, "shared": False, "pos_norm": "before_cat", **_DROPOUTS},
    "mutan": {"mm_dim": 1600, "rank": 15, "shared": False, "normalize": False, **_DROPOUTS},
    "tucker": {"mm_dim": 1600, "shared": False, "normalize": False, **_DROPOUTS},
    "mlb": _ELEMENTWISE,
    "linear_sum": _ELEMENTWISE,
    "mfb": {"mm_dim": 1200, "factor": 2, "activ_input": "relu", "activ_output": "relu", "normalize": False,
            "dropout_input": 0.0, "dropout_pre_norm": 0.0, "dropout_output": 0.0},
    "mfh": {"mm_dim": 1200, "factor": 2, "activ_input": "relu", "activ_output": "relu", "normalize": False,
            **_DROPOUTS},
    "mcb": {"mm_dim": 16000, "activ_output": "relu", "dropout_output": 0.0},
    "cat_mlp": {"dimensions": [500, 500], "activation": "relu", "dropout": 0.0},
}  # fmt: skip


def defaults(source: str, kind: str) -> dict[str, Any]:
    """MMF and ConfigILM: ConcatMLP's ``dimensions=None``; ConfigILM: MFH's ``dropout_pre_norm``."""
    found = dict(BLOCK_DEFAULTS[kind])
    if kind == "cat_mlp" and source != "block":
        found["dimensions"] = None
    if kind == "mfh" and source == "configilm":
        del found["dropout_pre_lin"]
        found["dropout_pre_norm"] = 0.0
    return found


def resolve(source: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The options with the reference constructors' keyword defaults filled in."""
    kind = canonical_kind(options["type"])
    return {**defaults(source, kind), **options, "type": kind}


def canonical_kind(type_name: str) -> str:
    """MMF's factory name and ConfigILM's class names, as block.bootstrap's factory names."""
    names = {"concat_mlp": "cat_mlp", "ConcatMLP": "cat_mlp", "Block": "block", "BlockTucker": "block_tucker"}
    return names.get(type_name, type_name.lower())


# --------------------------------------------------------------------------------- forward pieces
def _linear(state: State, name: str, x: Tensor) -> Tensor:
    return F.linear(x, state[f"{name}.weight"], state[f"{name}.bias"])


def _ssq_l2(z: Tensor) -> Tensor:
    # The references' power normalisation: a difference of two square roots, then L2 along dim 1.
    return F.normalize(torch.sqrt(F.relu(z)) - torch.sqrt(F.relu(-z)), p=2, dim=1)


def _act(name: str | None, x: Tensor) -> Tensor:
    return getattr(F, name)(x) if name else x


def _drop(x: Tensor, p: float, train: bool) -> Tensor:
    return F.dropout(x, p=p, training=train) if p > 0 else x


def _circular_convolution(a: Tensor, b: Tensor) -> Tensor:
    """``out[k] = sum_i a[i] b[(k - i) mod m]``, term by term."""
    m = a.shape[-1]
    return sum(a[:, i : i + 1] * torch.roll(b, shifts=i, dims=-1) for i in range(m))  # type: ignore[return-value]


# -------------------------------------------------------------------------------------- forwards
def _chunked(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool, chunk_core) -> Tensor:
    """Block and BlockTucker: projections, a loop over the chunks, normalisation before or after the
    concatenation; ``chunk_core(chunk, part0, part1)`` is each chunk's own bilinear map."""
    x0, x1 = _linear(state, "linear0", x0), _linear(state, "linear1", x1)
    x0, x1 = _drop(x0, o["dropout_input"], train), _drop(x1, o["dropout_input"], train)
    zs, begin = [], 0
    for chunk, size in enumerate(reference_chunk_sizes(o["mm_dim"], o["chunks"])):
        z = chunk_core(chunk, x0[:, begin : begin + size], x1[:, begin : begin + size])
        zs.append(_ssq_l2(z) if o["pos_norm"] == "before_cat" else z)
        begin += size
    z = torch.cat(zs, 1)
    z = _ssq_l2(z) if o["pos_norm"] == "after_cat" else z
    out = _linear(state, "linear_out", _drop(z, o["dropout_pre_lin"], train))
    return _drop(out, o["dropout_output"], train)


def _block(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
    def rank_terms(chunk: int, part0: Tensor, part1: Tensor) -> Tensor:
        left = _linear(state, f"merge_linears0.{chunk}", part0)
        right = _linear(state, f"merge_linears1.{chunk}", part1)
        return (left * right).view(part0.shape[0], o["rank"], -1).sum(1)  # rank is the slow index

    return _chunked(state, o, x0, x1, train, rank_terms)


def _block_tucker(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
    def full_core(chunk: int, part0: Tensor, part1: Tensor) -> Tensor:
        return F.bilinear(part0, part1, state[f"bilinears.{chunk}.weight"], state[f"bilinears.{chunk}.bias"])

    return _chunked(state, o, x0, x1, train, full_core)


def _mutan(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
    x0, x1 = _linear(state, "linear0", x0), _linear(state, "linear1", x1)
    x0, x1 = _drop(x0, o["dropout_input"], train), _drop(x1, o["dropout_input"], train)
    m = _linear(state, "merge_linear0", x0) * _linear(state, "merge_linear1", x1)
    z = m.view(-1, o["rank"], o["mm_dim"]).sum(1)
    z = _ssq_l2(z) if o["normalize"] else z
    out = _linear(state, "linear_out", _drop(z, o["dropout_pre_lin"], train))
    return _drop(out, o["dropout_output"], train)


def _tucker(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
    x0, x1 = _linear(state, "linear0", x0), _linear(state, "linear1", x1)
    x0, x1 = _drop(x0, o["dropout_input"], train), _drop(x1, o["dropout_input"], train)
    z = F.bilinear(x0, x1, state["bilinear.weight"], state["bilinear.bias"])
    z = _ssq_l2(z) if o["normalize"] else z
    out = _linear(state, "linear_out", _drop(z, o["dropout_pre_lin"], train))
    return _drop(out, o["dropout_output"], train)


def _elementwise(combine: Callable[[Tensor, Tensor], Tensor]) -> Callable[..., Tensor]:
    def forward(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
        x0 = _act(o["activ_input"], _linear(state, "linear0", x0))
        x1 = _act(o["activ_input"], _linear(state, "linear1", x1))
        x0, x1 = _drop(x0, o["dropout_input"], train), _drop(x1, o["dropout_input"], train)
        z = combine(x0, x1)
        z = _ssq_l2(z) if o["normalize"] else z
        out = _act(o["activ_output"], _linear(state, "linear_out", _drop(z, o["dropout_pre_lin"], train)))
        return _drop(out, o["dropout_output"], train)

    return forward


def _mfb(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
    x0 = _act(o["activ_input"], _linear(state, "linear0", x0))
    x1 = _act(o["activ_input"], _linear(state, "linear1", x1))
    x0, x1 = _drop(x0, o["dropout_input"], train), _drop(x1, o["dropout_input"], train)
    z = _drop(x0 * x1, o["dropout_pre_norm"], train)
    z = z.view(z.shape[0], o["mm_dim"], o["factor"]).sum(2)  # the factor is the fast index
    z = _ssq_l2(z) if o["normalize"] else z
    out = _act(o["activ_output"], _linear(state, "linear_out", z))
    return _drop(out, o["dropout_output"], train)


def _mfh(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
    p_pre = o.get("dropout_pre_lin", o.get("dropout_pre_norm", 0.0))
    pooled, skip = [], None
    for stage in range(2):
        a = _act(o["activ_input"], _linear(state, f"linear0_{stage}", x0))
        b = _act(o["activ_input"], _linear(state, f"linear1_{stage}", x1))
        a, b = _drop(a, o["dropout_input"], train), _drop(b, o["dropout_input"], train)
        skip = _drop(a * b if skip is None else a * b * skip, p_pre, train)
        z = skip.view(skip.shape[0], o["mm_dim"], o["factor"]).sum(2)
        pooled.append(_ssq_l2(z) if o["normalize"] else z)
    out = _act(o["activ_output"], _linear(state, "linear_out", torch.cat(pooled, 1)))
    return _drop(out, o["dropout_output"], train)


def _count_sketch_matrix(hashes: Tensor, signs: Tensor, mm_dim: int) -> Tensor:
    matrix = torch.zeros(hashes.shape[0], mm_dim, dtype=signs.dtype)
    for row, (column, sign) in enumerate(zip(hashes.tolist(), signs.tolist())):
        matrix[row, column] = sign
    return matrix


def _mcb(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool, *, dense: bool) -> Tensor:
    m = o["mm_dim"]
    if dense:  # MMF: dense sketch matrices, and the pooled vector scaled by mm_dim
        z = _circular_convolution(x0 @ state["mcb.sketch1"], x1 @ state["mcb.sketch2"]) * m
    else:
        s1 = _count_sketch_matrix(state["mcb.sketch1.h"], state["mcb.sketch1.s"], m)
        s2 = _count_sketch_matrix(state["mcb.sketch2.h"], state["mcb.sketch2.s"], m)
        z = _circular_convolution(x0 @ s1, x1 @ s2)
    out = _act(o["activ_output"], _linear(state, "linear_out", z))
    return _drop(out, o["dropout_output"], train)


def _cat_mlp(state: State, o: dict[str, Any], x0: Tensor, x1: Tensor, train: bool) -> Tensor:
    hidden = torch.cat([x0, x1], 1)
    layers = len(_dimensions(o)) + 1
    for index in range(layers):
        hidden = _linear(state, f"mlp.linears.{index}", hidden)
        if index < layers - 1:
            hidden = _drop(F.__dict__[o["activation"]](hidden), o["dropout"], train)
    return hidden


def _dimensions(o: dict[str, Any]) -> list[int]:
    return [500, 500] if o["dimensions"] is None else list(o["dimensions"])


def reference_forward(
    source: str, options: Mapping[str, Any], state: State, x0: Tensor, x1: Tensor, *, train: bool = False
) -> Tensor:
    """What the reference fusion built from ``options`` with ``state`` loaded returns for ``[x0, x1]``."""
    o = resolve(source, options)
    forwards: dict[str, Callable[..., Tensor]] = {
        "block": _block,
        "block_tucker": _block_tucker,
        "mutan": _mutan,
        "tucker": _tucker,
        "mlb": _elementwise(torch.mul),
        "linear_sum": _elementwise(torch.add),
        "mfb": _mfb,
        "mfh": _mfh,
        "cat_mlp": _cat_mlp,
    }
    if o["type"] == "mcb":
        return _mcb(state, o, x0, x1, train, dense=source == "mmf")
    return forwards[o["type"]](state, o, x0, x1, train)


# ---------------------------------------------------------------------------------- state dicts
def _random(*shape: int) -> Tensor:
    return torch.randn(*shape, dtype=torch.float64) / max(shape[-1], 1) ** 0.5


def _add_linear(state: State, name: str, fan_out: int, fan_in: int) -> None:
    state[f"{name}.weight"] = _random(fan_out, fan_in)
    state[f"{name}.bias"] = _random(fan_out)


def _alias(state: State, name: str, original: str) -> None:
    # A module registered under two names appears under both, holding the same tensors.
    state[f"{name}.weight"] = state[f"{original}.weight"]
    state[f"{name}.bias"] = state[f"{original}.bias"]


def reference_state(source: str, options: Mapping[str, Any]) -> State:
    """A random float64 state dict keyed as the reference class registers its modules."""
    o = resolve(source, options)
    kind, (d0, d1), out = o["type"], o["input_dims"], o["output_dim"]
    state: State = {}
    shared = o.get("shared", False)
    if kind in ("block", "block_tucker", "mutan", "tucker", "mlb", "linear_sum"):
        _add_linear(state, "linear0", o["mm_dim"], d0)
        # block.bootstrap's and MMF's Tucker re-create linear1 after the shared branch.
        if shared and not (kind == "tucker" and source != "configilm"):
            _alias(state, "linear1", "linear0")
        else:
            _add_linear(state, "linear1", o["mm_dim"], d1)
    if kind == "block":
        for chunk, size in enumerate(reference_chunk_sizes(o["mm_dim"], o["chunks"])):
            _add_linear(state, f"merge_linears0.{chunk}", o["rank"] * size, size)
            if shared:
                _alias(state, f"merge_linears1.{chunk}", f"merge_linears0.{chunk}")
            else:
                _add_linear(state, f"merge_linears1.{chunk}", o["rank"] * size, size)
    if kind == "block_tucker":
        for chunk, size in enumerate(reference_chunk_sizes(o["mm_dim"], o["chunks"])):
            state[f"bilinears.{chunk}.weight"] = _random(size, size, size)
            state[f"bilinears.{chunk}.bias"] = _random(size)
    if kind == "mutan":
        _add_linear(state, "merge_linear0", o["rank"] * o["mm_dim"], o["mm_dim"])
        if shared:
            _alias(state, "merge_linear1", "merge_linear0")
        else:
            _add_linear(state, "merge_linear1", o["rank"] * o["mm_dim"], o["mm_dim"])
    if kind == "tucker":
        state["bilinear.weight"] = _random(o["mm_dim"], o["mm_dim"], o["mm_dim"])
        state["bilinear.bias"] = _random(o["mm_dim"])
    if kind == "mfb":
        _add_linear(state, "linear0", o["mm_dim"] * o["factor"], d0)
        _add_linear(state, "linear1", o["mm_dim"] * o["factor"], d1)
    if kind == "mfh":
        for stage in range(2):
            _add_linear(state, f"linear0_{stage}", o["mm_dim"] * o["factor"], d0)
            _add_linear(state, f"linear1_{stage}", o["mm_dim"] * o["factor"], d1)
        if source == "configilm":
            _alias(state, "linear0", "linear0_0")
            _alias(state, "linear1", "linear1_0")
    if kind == "mcb":
        for index, dim in ((1, d0), (2, d1)):
            hashes = torch.randint(0, o["mm_dim"], (dim,))
            signs = torch.randint(0, 2, (dim,), dtype=torch.float64) * 2 - 1
            if source == "mmf":
                state[f"mcb.sketch{index}"] = _count_sketch_matrix(hashes, signs, o["mm_dim"])
            else:
                state[f"mcb.sketch{index}.h"], state[f"mcb.sketch{index}.s"] = hashes, signs
    if kind == "cat_mlp":
        widths = [d0 + d1, *_dimensions(o), out]
        for index in range(len(widths) - 1):
            _add_linear(state, f"mlp.linears.{index}", widths[index + 1], widths[index])
    else:
        _add_linear(state, "linear_out", out, 2 * o["mm_dim"] if kind == "mfh" else o["mm_dim"])
    return state
