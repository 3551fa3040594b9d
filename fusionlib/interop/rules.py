"""Rules: which reference keys become which fusionlib keys, with the two inverse maps.

The building blocks of `fusionlib.interop.layouts`: plain copies, ``nn.Linear`` pairs, per-chunk
tensors stacked on a new axis, modules the reference registers under two names, and keys to drop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import einops
import torch
from torch import Tensor

from .errors import InteropError

__all__ = [
    "Maps",
    "Rule",
    "Shape",
    "copied",
    "dropped",
    "identity",
    "linear_pair",
    "second_input",
    "stacked",
    "tied",
]

Shape = tuple[int, ...]
Maps = Callable[[Sequence[Tensor]], list[Tensor]]


@dataclass(frozen=True)
class Rule:
    """``load`` maps the tensors at ``reference`` to those at ``targets``; ``save`` is its inverse.

    Attributes:
        reference: reference keys, relative to the fusion.
        shapes: the shape expected at each reference key.
        targets: fusionlib keys (empty for the reference's empty chunk, which is dropped).
        integer: the reference keys that hold indices (MCB's hashes); the others hold floats.
    """

    reference: tuple[str, ...]
    shapes: tuple[Shape, ...]
    targets: tuple[str, ...]
    load: Maps
    save: Maps
    integer: tuple[str, ...] = ()


def identity(tensors: Sequence[Tensor]) -> list[Tensor]:
    return list(tensors)


def copied(reference: str, target: str, shape: Shape) -> Rule:
    return Rule((reference,), (shape,), (target,), identity, identity)


def linear_pair(reference: str, target: str, out_features: int, in_features: int) -> list[Rule]:
    return [
        copied(f"{reference}.weight", f"{target}.weight", (out_features, in_features)),
        copied(f"{reference}.bias", f"{target}.bias", (out_features,)),
    ]


_SHARED = (
    "with shared=True the reference holds one module under both names; was it trained with shared=False?"
)


def tied(rule: Rule, alias: Callable[[str], str], why: str = _SHARED) -> Rule:
    """The same rule with each reference key also present under ``alias(key)``, holding equal values."""
    aliases = tuple(alias(key) for key in rule.reference)
    width = len(rule.reference)

    def load(tensors: Sequence[Tensor]) -> list[Tensor]:
        for original, key, first, copy in zip(rule.reference, aliases, tensors[:width], tensors[width:]):
            if not torch.equal(first, copy):
                raise InteropError(f"{key} differs from {original}: {why}")
        return rule.load(tensors[:width])

    return replace(
        rule,
        reference=rule.reference + aliases,
        shapes=rule.shapes * 2,
        load=load,
        save=lambda tensors: rule.save(tensors) * 2,
    )


def second_input(key: str) -> str:
    """``linear0.weight -> linear1.weight``, ``merge_linears0.3.bias -> merge_linears1.3.bias``."""
    head, _, tail = key.partition(".")
    return f"{head[:-1]}1.{tail}"


def stacked(references: Sequence[str], shape: Shape, target: str, *, transpose: bool = False) -> Rule:
    """Per-chunk tensors of one shape stacked on a new first axis (``transpose``: each one transposed,
    Block's input-major factors from ``nn.Linear``'s output-major weights)."""
    pattern = "g o i -> g i o" if transpose else "g ... -> g ..."
    inverse = "g i o -> g o i" if transpose else "g ... -> g ..."

    def load(tensors: Sequence[Tensor]) -> list[Tensor]:
        return [einops.rearrange(torch.stack(list(tensors)), pattern).contiguous()]

    def save(tensors: Sequence[Tensor]) -> list[Tensor]:
        return [part.contiguous() for part in einops.rearrange(tensors[0], inverse).unbind(0)]

    return Rule(tuple(references), (shape,) * len(references), (target,), load, save)


def dropped(references: Sequence[str], shapes: Sequence[Shape]) -> Rule:
    """Keys the reference has and fusionlib does not need (Block's empty last chunk)."""
    return Rule(
        tuple(references),
        tuple(shapes),
        (),
        lambda _: [],
        lambda _: [torch.empty(shape) for shape in shapes],
    )
