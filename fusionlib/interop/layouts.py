"""Where each weight lives in the reference state dict and in fusionlib's, and how one becomes the other.

A `Rule` ties some reference keys to some fusionlib keys with a pair of inverse maps. The layouts
differ in three ways:

- the reference keeps one ``nn.Linear`` per chunk (``merge_linears0.{c}``) or one ``nn.Bilinear`` per
  chunk (``bilinears.{c}``); fusionlib stacks the chunks of one size, and Block's stack is input-major,
  the transpose of ``nn.Linear``'s weight, so its batched multiply reads it as stored;
- shared modules appear under every name that refers to them (``linear0`` and ``linear1``); fusionlib
  keeps one copy, and loading checks that the copies agree;
- MCB's sketches are ``h``/``s`` buffers in block.bootstrap and dense ``(d, mm_dim)`` matrices with a
  factor ``mm_dim`` on the pooled vector in MMF; fusionlib keeps hashes and signs, and folds MMF's
  factor into the output layer's weight.
"""

from __future__ import annotations

import itertools

from ..functional import size_groups
from .options import ReferenceSpec
from .rules import Rule, copied, dropped, linear_pair, second_input, stacked, tied
from .sketches import dense_sketches, scaled, sketch_buffers

__all__ = ["Rule", "layout"]


# --------------------------------------------------------------------------------------- per type
def _projections(spec: ReferenceSpec, width: int) -> list[Rule]:
    rules = [
        rule
        for index, dim in enumerate(spec.input_dims)
        for rule in linear_pair(f"linear{index}", f"projections.linears.{index}", width, dim)
    ]
    if spec.fusion_kwargs.get("shared"):
        return [tied(rule, second_input) for rule in rules[:2]]
    return rules


def _block_merges(spec: ReferenceSpec) -> list[Rule]:
    rank, sizes = spec.options["rank"], spec.chunk_sizes
    shared = spec.fusion_kwargs["shared"]
    rules = []
    for index in range(1 if shared else 2):
        start = 0
        for group, (count, size) in enumerate(size_groups([s for s in sizes if s > 0])):
            chunks = range(start, start + count)
            prefix, target = f"merge_linears{index}", f"merges.{index}"
            rules += [
                stacked(
                    [f"{prefix}.{c}.weight" for c in chunks],
                    (rank * size, size),
                    f"{target}.weights.{group}",
                    transpose=True,
                ),
                stacked([f"{prefix}.{c}.bias" for c in chunks], (rank * size,), f"{target}.biases.{group}"),
            ]
            start += count
        if sizes[-1] == 0:
            empty = len(sizes) - 1
            rules.append(dropped([f"{prefix}.{empty}.weight", f"{prefix}.{empty}.bias"], [(0, 0), (0,)]))
    return [tied(rule, second_input) for rule in rules] if shared else rules


def _block_tucker_cores(spec: ReferenceSpec) -> list[Rule]:
    rules, start = [], 0
    for group, (count, size) in enumerate(size_groups(spec.chunk_sizes)):
        chunks = range(start, start + count)
        rules += [
            stacked([f"bilinears.{c}.weight" for c in chunks], (size, size, size), f"cores.weights.{group}"),
            stacked([f"bilinears.{c}.bias" for c in chunks], (size,), f"cores.biases.{group}"),
        ]
        start += count
    return rules


def _mutan_merges(spec: ReferenceSpec) -> list[Rule]:
    mm_dim, rank = spec.options["mm_dim"], spec.options["rank"]
    rules = [
        rule
        for index in range(2)
        for rule in linear_pair(f"merge_linear{index}", f"merges.{index}", rank * mm_dim, mm_dim)
    ]
    if spec.fusion_kwargs["shared"]:
        return [tied(rule, second_input) for rule in rules[:2]]
    return rules


def _factor_stages(spec: ReferenceSpec, stages: int) -> list[Rule]:
    expanded = spec.options["mm_dim"] * spec.options["factor"]
    rules = []
    for stage in range(stages):
        for index, dim in enumerate(spec.input_dims):
            reference = f"linear{index}_{stage}" if stages > 1 else f"linear{index}"
            linear = linear_pair(reference, f"stages.{stage}.linears.{index}", expanded, dim)
            if stages > 1 and stage == 0 and spec.dialect.mfh_alias_keys:
                # ConfigILM also registers the first stage as linear0/linear1.
                why = "ConfigILM's MFH registers its first stage under both names"
                linear = [tied(rule, lambda key: key.replace("_0.", ".", 1), why) for rule in linear]
            rules += linear
    return rules


def _mlp(spec: ReferenceSpec) -> list[Rule]:
    widths = [sum(spec.input_dims), *spec.options["dimensions"], spec.output_dim]
    return [
        rule
        for index, (fan_in, fan_out) in enumerate(itertools.pairwise(widths))
        for rule in linear_pair(f"mlp.linears.{index}", f"linears.{index}", fan_out, fan_in)
    ]


def layout(spec: ReferenceSpec) -> list[Rule]:
    """Every rule of one fusion: the reference keys and their fusionlib counterparts."""
    kind, options = spec.kind, spec.options
    if kind == "cat_mlp":
        return _mlp(spec)
    mm_dim = options["mm_dim"]
    output = linear_pair("linear_out", "linear_out", spec.output_dim, 2 * mm_dim if kind == "mfh" else mm_dim)
    if kind == "block":
        return _projections(spec, mm_dim) + _block_merges(spec) + output
    if kind == "block_tucker":
        return _projections(spec, mm_dim) + _block_tucker_cores(spec) + output
    if kind == "mutan":
        return _projections(spec, mm_dim) + _mutan_merges(spec) + output
    if kind == "tucker":
        core = [
            copied("bilinear.weight", "core", (mm_dim, mm_dim, mm_dim)),
            copied("bilinear.bias", "core_bias", (mm_dim,)),
        ]
        return _projections(spec, mm_dim) + core + output
    if kind in ("mlb", "linear_sum"):
        return _projections(spec, mm_dim) + output
    if kind in ("mfb", "mfh"):
        return _factor_stages(spec, 2 if kind == "mfh" else 1) + output
    if kind == "mcb":
        if spec.dialect.dense_mcb:
            return [*dense_sketches(spec), scaled(output[0], mm_dim), output[1]]
        return sketch_buffers(spec) + output
    raise AssertionError(f"no layout for {kind}")  # every ReferenceType has one above
