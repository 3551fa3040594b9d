"""The reference code bases and their fusion types: names, options with their defaults, and quirks.

block.bootstrap.pytorch (``"block"``) is the original; MMF (``"mmf"``) and ConfigILM (``"configilm"``)
copied it with the same attribute names, so a state dict moves between them unchanged except where a
dialect says otherwise below:

- MMF names ConcatMLP ``"concat_mlp"``, accepts ``dimensions=None`` for ``[500, 500]``, and stores MCB's
  count sketches as dense ``(d, mm_dim)`` matrices with the pooled vector multiplied by ``mm_dim``.
- ConfigILM has no MCB, really shares Tucker's projection when ``shared=True`` (block.bootstrap and MMF
  re-create ``linear1`` after the ``shared`` branch, so theirs never is), names MFH's pre-pooling
  dropout ``dropout_pre_norm``, and registers MFH's first-stage projections twice (as ``linear0_0`` and
  ``linear0``, so both keys are in its state dict).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from .errors import InteropError

__all__ = ["DIALECTS", "SOURCES", "Dialect", "ReferenceType", "dialect", "reference_type"]

_THREE_DROPOUTS = {"dropout_input": 0.0, "dropout_pre_lin": 0.0, "dropout_output": 0.0}
_ELEMENTWISE = {
    "mm_dim": 1200,
    "activ_input": "relu",
    "activ_output": "relu",
    "normalize": False,
    **_THREE_DROPOUTS,
}


@dataclass(frozen=True)
class ReferenceType:
    """One fusion class of a reference code base.

    Attributes:
        kind: the block.bootstrap factory name, used for it in every dialect (``"block_tucker"``).
        type_name: the ``type`` this dialect writes in an options dict.
        class_name: the Python class name (``"BlockTucker"``), also accepted as a ``type``.
        defaults: every constructor option but ``input_dims`` and ``output_dim``, with its default.
    """

    kind: str
    type_name: str
    class_name: str
    defaults: Mapping[str, Any]


@dataclass(frozen=True)
class Dialect:
    """A reference code base: its display name and the fusion types it has."""

    name: str
    title: str
    types: Mapping[str, ReferenceType] = field(repr=False)
    tucker_shares: bool = False
    dense_mcb: bool = False
    mfh_alias_keys: bool = False


def _types(
    overrides: Mapping[str, Mapping[str, Any]], *, drop: tuple[str, ...] = ()
) -> dict[str, ReferenceType]:
    base: dict[str, tuple[str, dict[str, Any]]] = {
        "block": ("Block", {"mm_dim": 1600, "chunks": 20, "rank": 15, "shared": False, **_THREE_DROPOUTS,
                            "pos_norm": "before_cat"}),
        "block_tucker": ("BlockTucker", {"mm_dim": 1600, "chunks": 20, "shared": False, **_THREE_DROPOUTS,
                                         "pos_norm": "before_cat"}),
        "mutan": ("Mutan", {"mm_dim": 1600, "rank": 15, "shared": False, "normalize": False,
                            **_THREE_DROPOUTS}),
        "tucker": ("Tucker", {"mm_dim": 1600, "shared": False, "normalize": False, **_THREE_DROPOUTS}),
        "mlb": ("MLB", dict(_ELEMENTWISE)),
        "linear_sum": ("LinearSum", dict(_ELEMENTWISE)),
        "mfb": ("MFB", {"mm_dim": 1200, "factor": 2, "activ_input": "relu", "activ_output": "relu",
                        "normalize": False, "dropout_input": 0.0, "dropout_pre_norm": 0.0,
                        "dropout_output": 0.0}),
        "mfh": ("MFH", {"mm_dim": 1200, "factor": 2, "activ_input": "relu", "activ_output": "relu",
                        "normalize": False, **_THREE_DROPOUTS}),
        "mcb": ("MCB", {"mm_dim": 16000, "activ_output": "relu", "dropout_output": 0.0}),
        "cat_mlp": ("ConcatMLP", {"dimensions": [500, 500], "activation": "relu", "dropout": 0.0}),
    }  # fmt: skip
    types = {}
    for kind, (class_name, defaults) in base.items():
        if kind in drop:
            continue
        override = overrides.get(kind, {})
        merged = {name: value for name, value in defaults.items() if name not in override.get("remove", ())}
        merged.update(override.get("defaults", {}))
        types[kind] = ReferenceType(
            kind, override.get("type_name", kind), class_name, MappingProxyType(merged)
        )
    return types


DIALECTS: Mapping[str, Dialect] = MappingProxyType(
    {
        "block": Dialect("block", "block.bootstrap.pytorch", _types({})),
        "mmf": Dialect(
            "mmf",
            "MMF",
            _types({"cat_mlp": {"type_name": "concat_mlp", "defaults": {"dimensions": None}}}),
            dense_mcb=True,
        ),
        "configilm": Dialect(
            "configilm",
            "ConfigILM",
            _types(
                {
                    "cat_mlp": {"defaults": {"dimensions": None}},
                    "mfh": {"remove": ("dropout_pre_lin",), "defaults": {"dropout_pre_norm": 0.0}},
                },
                drop=("mcb",),
            ),
            tucker_shares=True,
            mfh_alias_keys=True,
        ),
    }
)
SOURCES = tuple(DIALECTS)


def dialect(source: str) -> Dialect:
    """The dialect named ``source`` (``"block"``, ``"mmf"`` or ``"configilm"``)."""
    if source not in DIALECTS:
        raise InteropError(f"source must be one of {', '.join(map(repr, SOURCES))}, got {source!r}")
    return DIALECTS[source]


def _squash(name: str) -> str:
    return name.strip().lower().replace("_", "").replace("-", "")


def reference_type(source: str, type_name: Any) -> ReferenceType:
    """The fusion type an options dict's ``type`` names, by factory name or class name, in any case.

    ``"cat_mlp"`` and ``"concat_mlp"`` are both ConcatMLP in every dialect.
    """
    found = dialect(source)
    if not isinstance(type_name, str):
        raise InteropError(f"options['type'] must be a str, got {type_name!r}")
    wanted = _squash(type_name)
    for ref in found.types.values():
        if wanted in {_squash(ref.kind), _squash(ref.type_name), _squash(ref.class_name)} or (
            ref.kind == "cat_mlp" and wanted == "concatmlp"
        ):
            return ref
    names = ", ".join(repr(ref.type_name) for ref in found.types.values())
    missing = " (ConfigILM has no MCB)" if source == "configilm" and wanted == "mcb" else ""
    raise InteropError(
        f"options['type']={type_name!r} is not a {found.title} fusion{missing}; choose one of {names}"
    )
