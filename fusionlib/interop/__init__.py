"""Bring fusions trained with block.bootstrap.pytorch, MMF or ConfigILM to fusionlib, and back.

Those code bases build a fusion from an options dict, ``{'type': 'block', 'input_dims': [...],
'output_dim': ..., 'mm_dim': ..., ...}``, with their own defaults (MLB, MFB, MFH, LinearSum and MCB
apply a ReLU to their output unless ``activ_output`` says otherwise; fusionlib does not by default).
`from_reference` reads such a dict with those defaults, builds the fusionlib fusion that
computes the same function and loads the reference state dict into it; `to_reference` goes the
other way. Every mismatch (a missing or unexpected key, a wrong shape, an option fusionlib cannot
reproduce) raises `InteropError` naming it, before anything is loaded.

``source`` picks the code base: ``"block"`` (block.bootstrap.pytorch, the default), ``"mmf"`` or
``"configilm"``; where they differ, see `fusionlib.interop.dialects`. ``prefix`` addresses a
fusion inside a whole model's state dict (``"fusion."``); the other entries pass through unchanged.

Examples:
    >>> import torch, fusionlib as fl
    >>> from fusionlib import interop
    >>> options = {"type": "mlb", "input_dims": [8, 6], "output_dim": 3, "mm_dim": 16}
    >>> interop.fusion_config(options)["activ_output"]  # the reference's default, kept
    'relu'
    >>> mlb = fl.create(**interop.fusion_config(options))
    >>> options_back, state = interop.to_reference(mlb)
    >>> sorted(state)
    ['linear0.bias', 'linear0.weight', 'linear1.bias', 'linear1.weight', 'linear_out.bias', 'linear_out.weight']
    >>> again = interop.from_reference(options_back, state)
    >>> x, y = torch.randn(2, 8), torch.randn(2, 6)
    >>> torch.equal(again(x, y), mlb(x, y))
    True
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import Fusion, create
from .convert import check_state_dict, fusionlib_to_reference, reference_to_fusionlib, split_prefix
from .dialects import SOURCES
from .errors import InteropError
from .options import spec_from_fusion, spec_from_options

__all__ = [
    "SOURCES",
    "InteropError",
    "convert_state_dict",
    "from_reference",
    "fusion_config",
    "reference_options",
    "reference_state_dict",
    "to_reference",
]


def fusion_config(options: Mapping[str, Any], *, source: str = "block") -> dict[str, Any]:
    """The fusionlib config (``fusionlib.create(**config)``) that computes what ``options`` builds.

    Args:
        options: a reference options dict with ``type``, ``input_dims`` and ``output_dim``; the other
            options take the reference's defaults.
        source: ``"block"``, ``"mmf"`` or ``"configilm"``.
    """
    return spec_from_options(options, source).fusion_config()


def convert_state_dict(
    options: Mapping[str, Any],
    state_dict: Mapping[str, Tensor],
    *,
    source: str = "block",
    prefix: str = "",
) -> dict[str, Tensor]:
    """A reference state dict in fusionlib's layout.

    With ``prefix`` the fusion's entries are those under it (a whole model's checkpoint); they are
    converted in place and the other entries pass through, so the result loads into the same model
    with the fusion swapped for fusionlib's. Without it, every entry must belong to the fusion.
    """
    return reference_to_fusionlib(spec_from_options(options, source), state_dict, prefix)


def from_reference(
    options: Mapping[str, Any],
    state_dict: Mapping[str, Tensor] | None = None,
    *,
    source: str = "block",
    prefix: str = "",
    input_names: Sequence[str] | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> Fusion:
    """Build the fusionlib fusion matching ``options`` and load the reference ``state_dict`` into it.

    Args:
        options: the reference options dict (``type``, ``input_dims``, ``output_dim``, ...).
        state_dict: the reference fusion's weights; ``None`` leaves the fresh initialisation.
        source: ``"block"``, ``"mmf"`` or ``"configilm"``.
        prefix: take the fusion's entries from under this prefix of a whole model's state dict and
            ignore the rest.
        input_names: names for the inputs, in the reference's order (the fusion then takes its inputs
            by name as well, `fusionlib.Fusion`); ``None``: by position only, as the reference.
        device: where to build the fusion (the weights are copied in).
        dtype: the fusion's floating-point dtype (the weights are cast to it).

    Returns:
        The fusion; in eval mode it computes the reference fusion's outputs (up to float rounding).
    """
    spec = spec_from_options(options, source)
    if state_dict is not None:
        state_dict = check_state_dict(state_dict)
    config = spec.fusion_config()
    if input_names is not None:
        names, dims = tuple(input_names), config["input_dims"]
        if len(names) != len(dims):
            raise InteropError(
                f"input_names must name each of the {len(dims)} inputs (input_dims={list(dims)}), got {list(names)}"
            )
        repeated = sorted({name for name in names if names.count(name) > 1}, key=names.index)
        if repeated:
            raise InteropError(f"input_names must be distinct, got {repeated[0]!r} twice in {list(names)}")
        config["input_dims"] = dict(zip(names, dims))
    fusion = create(config.pop("name"), **config, device=device, dtype=dtype)
    if state_dict is not None:
        own = {key: value for key, value in state_dict.items() if key.startswith(prefix)}
        converted = reference_to_fusionlib(spec, own, prefix)
        fusion.load_state_dict(split_prefix(converted, prefix), strict=True)
    return fusion


def reference_options(fusion: nn.Module, *, source: str = "block") -> dict[str, Any]:
    """The reference options dict, every option explicit, that builds the counterpart of ``fusion``."""
    return spec_from_fusion(fusion, source).reference_options()


def reference_state_dict(
    fusion: nn.Module,
    state_dict: Mapping[str, Tensor] | None = None,
    *,
    source: str = "block",
    prefix: str = "",
) -> dict[str, Tensor]:
    """``fusion``'s weights in the reference layout.

    ``state_dict`` defaults to ``fusion.state_dict()``; pass a whole model's with the fusion's
    ``prefix`` to convert that part and keep the rest.
    """
    spec = spec_from_fusion(fusion, source)
    if state_dict is None:
        state_dict = {prefix + key: value for key, value in fusion.state_dict().items()}
    return fusionlib_to_reference(spec, state_dict, prefix)


def to_reference(fusion: nn.Module, *, source: str = "block") -> tuple[dict[str, Any], dict[str, Tensor]]:
    """``(options, state_dict)``: what the reference factory and ``load_state_dict`` take."""
    return reference_options(fusion, source=source), reference_state_dict(fusion, source=source)
