"""Reference options dicts to fusionlib hyperparameters and back.

A `ReferenceSpec` holds both sides of one fusion: the reference options (every one resolved with
its dialect's default) and the fusionlib fusion that computes the same function. Options that the
reference accepts but fusionlib cannot reproduce, or the reverse, raise `InteropError` naming
the option.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from torch import nn

from .. import Fusion, registered_name
from ..functional import chunk_sizes
from . import values
from .dialects import DIALECTS, Dialect, ReferenceType, dialect, reference_type
from .errors import InteropError

__all__ = ["ReferenceSpec", "reference_chunk_sizes", "spec_from_fusion", "spec_from_options"]

_CHUNKED = ("block", "block_tucker")


@dataclass(frozen=True)
class ReferenceSpec:
    """One fusion seen from both sides.

    Attributes:
        dialect: the reference code base.
        ref: the reference fusion type.
        input_dims: the two input sizes.
        output_dim: the output size.
        options: every reference constructor option but the sizes, defaults filled in.
        fusion_name: the fusionlib registry name.
        fusion_kwargs: the fusionlib hyperparameters that give the same function.
    """

    dialect: Dialect
    ref: ReferenceType
    input_dims: tuple[int, int]
    output_dim: int
    options: dict[str, Any]
    fusion_name: str
    fusion_kwargs: dict[str, Any]

    @property
    def kind(self) -> str:
        return self.ref.kind

    def reference_options(self) -> dict[str, Any]:
        """The options dict the reference factory takes: ``type``, the sizes, then every option."""
        return {
            "type": self.ref.type_name,
            "input_dims": list(self.input_dims),
            "output_dim": self.output_dim,
            **self.options,
        }

    def fusion_config(self) -> dict[str, Any]:
        """``fusionlib.create(**config)`` builds the matching fusion."""
        kwargs = {k: list(v) if isinstance(v, tuple) else v for k, v in self.fusion_kwargs.items()}
        return {
            "name": self.fusion_name,
            "input_dims": list(self.input_dims),
            "output_dim": self.output_dim,
            **kwargs,
        }

    @property
    def chunk_sizes(self) -> list[int]:
        """Block and BlockTucker: the reference's chunk sizes (a trailing 0 is possible)."""
        return reference_chunk_sizes(self.options["mm_dim"], self.options["chunks"])


def reference_chunk_sizes(dim: int, chunks: int) -> list[int]:
    """The chunk split of block.bootstrap's ``get_sizes_list``, re-derived from its description.

    ``ceil(dim / chunks)`` per chunk, the last one absorbing the difference; when that difference makes
    the last size negative, the last chunks give up one feature each. It can leave a last chunk of size
    0 (``dim=20, chunks=6`` gives ``[4, 4, 4, 4, 4, 0]``), which fusionlib never builds.
    """
    size = -(-dim // chunks)
    sizes = [size] * chunks
    sizes[-1] -= sum(sizes) - dim
    if sizes[-1] < 0:
        missing = sizes[-2] - sizes[-1]
        sizes[-1] = sizes[-2]
        for index in range(missing):
            sizes[-index - 1] -= 1
    return sizes


# ---------------------------------------------------------------------------- options -> fusionlib
def spec_from_options(options: Mapping[str, Any], source: str = "block") -> ReferenceSpec:
    """Resolve a reference options dict (``{'type': 'block', 'input_dims': [...], ...}``)."""
    if not isinstance(options, Mapping):
        raise InteropError(f"options must be a dict, got {type(options).__name__}")
    found = dialect(source)
    for required in ("type", "input_dims", "output_dim"):
        if required not in options:
            raise InteropError(f"options has no {required!r}; the reference factory needs it")
    ref = reference_type(source, options["type"])
    given = {k: v for k, v in options.items() if k not in ("type", "input_dims", "output_dim")}
    unknown = sorted(set(given) - set(ref.defaults))
    if unknown:
        raise InteropError(
            f"{found.title} {ref.class_name} has no option {unknown[0]!r}{_rename_hint(ref, unknown[0])}; "
            f"its options are {', '.join(ref.defaults)}"
        )
    dims = options["input_dims"]
    if not isinstance(dims, (str, bytes, Mapping)) and hasattr(dims, "__iter__"):
        dims = list(dims)  # a tuple, a numpy array or a tensor of sizes, as fl.create takes them
    if not isinstance(dims, list) or len(dims) != 2:
        raise InteropError(
            f"options['input_dims'] must list the 2 input sizes (the reference fusions are binary), got {dims!r}"
        )
    input_dims = (
        values.positive_int(ref, "input_dims[0]", dims[0]),
        values.positive_int(ref, "input_dims[1]", dims[1]),
    )
    output_dim = values.positive_int(ref, "output_dim", options["output_dim"])
    resolved = {**ref.defaults, **given}
    kwargs = _fusion_kwargs(found, ref, resolved)
    if ref.kind == "cat_mlp":
        resolved["dimensions"] = list(kwargs["dimensions"])
    return ReferenceSpec(found, ref, input_dims, output_dim, resolved, ref.kind, kwargs)


def _rename_hint(ref: ReferenceType, option: str) -> str:
    renamed = {"dropout_pre_norm": "dropout_pre_lin", "dropout_pre_lin": "dropout_pre_norm"}
    if ref.kind == "mfh" and option in renamed:
        return (
            f" (block.bootstrap and MMF call MFH's pre-pooling dropout 'dropout_pre_lin', ConfigILM "
            f"'dropout_pre_norm': use {renamed[option]!r} or the other source)"
        )
    return ""


def _fusion_kwargs(source: Dialect, ref: ReferenceType, opts: dict[str, Any]) -> dict[str, Any]:
    """fusionlib's hyperparameters for the reference options (the fusion's registry name is ``ref.kind``)."""
    kind = ref.kind
    if kind == "cat_mlp":
        dimensions = tuple(values.dimensions(ref, opts["dimensions"], source))
        # With no hidden layer the reference never calls its activation, so None builds and runs there.
        return {
            "dimensions": dimensions,
            "activ_hidden": values.activation(ref, "activation", opts["activation"], optional=not dimensions),
            "dropout_hidden": values.dropout(ref, "dropout", opts["dropout"]),
        }
    kwargs: dict[str, Any] = {}
    for name, value in opts.items():
        if name.startswith("dropout"):
            kwargs[name] = values.dropout(ref, name, value)
        elif name.startswith("activ_"):
            kwargs[name] = values.activation(ref, name, value)
        elif name in ("mm_dim", "chunks", "rank", "factor"):
            kwargs[name] = values.positive_int(ref, name, value)
        elif name in ("shared", "normalize"):
            kwargs[name] = values.flag(ref, name, value)
    if kind in _CHUNKED:
        kwargs["normalize"] = True  # the reference always normalises Block and BlockTucker
        if opts["pos_norm"] not in ("before_cat", "after_cat"):
            raise InteropError(
                f"{values.where(ref, 'pos_norm')} must be 'before_cat' or 'after_cat', got {opts['pos_norm']!r}"
            )
        kwargs["pos_norm"] = opts["pos_norm"]
        kwargs["chunks"] = _fusionlib_chunks(ref, kwargs["mm_dim"], kwargs["chunks"])
    if kind == "tucker" and not source.tucker_shares:
        kwargs["shared"] = False  # linear1 is re-created after the shared branch: never shared there
    if kind == "mfh":
        kwargs["order"] = 2
        kwargs["dropout_pre_norm"] = kwargs.pop("dropout_pre_lin", kwargs.get("dropout_pre_norm", 0.0))
    if kind == "mcb":
        kwargs["normalize"] = False
    return kwargs


def _fusionlib_chunks(ref: ReferenceType, mm_dim: int, chunks: int) -> int:
    """fusionlib's ``chunks`` for the reference split; the reference's empty last chunk is dropped."""
    sizes = reference_chunk_sizes(mm_dim, chunks)
    if (
        min(sizes) < 0
        or sizes.count(0) > (1 if ref.kind == "block" else 0)
        or (0 in sizes and sizes[-1] != 0)
    ):
        raise InteropError(
            f"{ref.class_name} with mm_dim={mm_dim} and chunks={chunks} splits into {sizes}, which the "
            "reference cannot build"
        )
    return chunks - 1 if sizes[-1] == 0 else chunks


# ---------------------------------------------------------------------------- fusionlib -> options
def spec_from_fusion(fusion: nn.Module, source: str = "block") -> ReferenceSpec:
    """The reference options that compute what ``fusion`` computes, or an error naming what cannot."""
    found = dialect(source)
    if not isinstance(fusion, Fusion):
        raise InteropError(f"{type(fusion).__qualname__} is not one of fusionlib's fusions")
    try:
        name = registered_name(type(fusion))
    except ValueError:
        raise InteropError(
            f"{type(fusion).__qualname__} is not one of fusionlib's fusions (not registered)"
        ) from None
    if name == "bilinear":
        raise InteropError(f"fusionlib's Bilinear has no counterpart in {found.title}")
    if not any(name in known.types for known in DIALECTS.values()):
        raise InteropError(
            f"fusionlib's {type(fusion).__name__} ({name!r}) has no counterpart in {found.title}"
        )
    ref = reference_type(source, name)
    if fusion.missing_inputs:
        raise InteropError(
            f"this {type(fusion).__name__} was built with missing_inputs=True; {found.title} fusions have no "
            "absent inputs, nor a place for the learned placeholders: convert a fusion built without it "
            "(load this one's state dict into it, leaving out 'placeholders.*')"
        )
    hp = fusion.hyperparameters()
    dims = tuple(fusion.input_dims)
    if len(dims) != 2:
        raise InteropError(
            f"{found.title} fusions are binary; this {ref.class_name} fuses {len(dims)} inputs "
            f"(input_dims={list(dims)})"
        )
    options = {k: v for k, v in _reference_values(found, ref, hp).items() if k in ref.defaults}
    spec = ReferenceSpec(found, ref, (dims[0], dims[1]), fusion.output_dim, options, name, hp)
    _check_expressible(spec, hp)
    return spec


def _reference_values(source: Dialect, ref: ReferenceType, hp: dict[str, Any]) -> dict[str, Any]:
    """fusionlib's hyperparameters under the reference's names; the caller keeps the reference's options."""
    values = dict(hp)
    if ref.kind == "mfh" and "dropout_pre_lin" in ref.defaults:
        values["dropout_pre_lin"] = values.pop("dropout_pre_norm")
    if ref.kind == "tucker" and not source.tucker_shares:
        values["shared"] = False  # written with both projections: the reference's flag would not share
    if ref.kind == "cat_mlp":
        values["dimensions"] = list(hp["dimensions"])
        values["activation"] = values.pop("activ_hidden")
        values["dropout"] = values.pop("dropout_hidden")
    return values


def _check_expressible(spec: ReferenceSpec, hp: dict[str, Any]) -> None:
    ref, title = spec.ref, spec.dialect.title
    if ref.kind in _CHUNKED:
        if not hp["normalize"]:
            raise InteropError(
                f"{title}'s {ref.class_name} always normalises; this fusion has normalize=False"
            )
        ours = list(chunk_sizes(hp["mm_dim"], hp["chunks"]))
        theirs = reference_chunk_sizes(hp["mm_dim"], hp["chunks"])
        if theirs != ours:
            raise InteropError(
                f"{ref.class_name} chunks={hp['chunks']} with mm_dim={hp['mm_dim']} splits into {ours} in "
                f"fusionlib but {theirs} in {title}; choose chunks so that the splits agree"
            )
    if ref.kind == "mfh" and hp["order"] != 2:
        raise InteropError(f"{title}'s MFH has two stages; this one has order={hp['order']}")
    if ref.kind == "mcb" and hp["normalize"]:
        raise InteropError(f"{title}'s MCB does not normalise; this one has normalize=True")
    if ref.kind == "cat_mlp" and hp["activ_hidden"] is None and hp["dimensions"]:
        raise InteropError(
            f"{title}'s ConcatMLP needs an activation between layers; this one has activ_hidden=None"
        )
