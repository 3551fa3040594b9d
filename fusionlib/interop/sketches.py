"""MCB's count sketches in the two reference layouts.

block.bootstrap keeps each sketch as buffers ``mcb.sketch{i}.h`` (indices) and ``.s`` (signs), which are
fusionlib's buffers as they are. MMF keeps a dense ``(d, mm_dim)`` matrix with one +-1 per row and
multiplies the pooled vector by ``mm_dim``; fusionlib reads the hashes and signs off the matrix and folds
the factor into the output layer's weight.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from torch import Tensor

from .errors import InteropError
from .options import ReferenceSpec
from .rules import Rule, identity

__all__ = ["dense_sketches", "scaled", "sketch_buffers"]


def sketch_buffers(spec: ReferenceSpec) -> list[Rule]:
    """block.bootstrap: ``mcb.sketch{i}.h`` (indices) and ``.s`` (signs), fusionlib's buffers as they are."""
    mm_dim = spec.options["mm_dim"]
    rules = []
    for index, dim in enumerate(spec.input_dims):
        hashes, signs = f"mcb.sketch{index + 1}.h", f"mcb.sketch{index + 1}.s"

        def load(tensors: Sequence[Tensor], hashes: str = hashes, signs: str = signs) -> list[Tensor]:
            _check_sketch(hashes, tensors[0], signs, tensors[1], mm_dim)
            return list(tensors)

        targets = (f"sketch_hashes_{index}", f"sketch_signs_{index}")
        rules.append(Rule((hashes, signs), ((dim,), (dim,)), targets, load, identity, integer=(hashes,)))
    return rules


def _check_sketch(hashes_key: str, hashes: Tensor, signs_key: str, signs: Tensor, mm_dim: int) -> None:
    if hashes.numel() and (int(hashes.min()) < 0 or int(hashes.max()) >= mm_dim):
        raise InteropError(
            f"{hashes_key} must hold indices in [0, mm_dim={mm_dim}), got values in "
            f"[{int(hashes.min())}, {int(hashes.max())}]"
        )
    if not bool(((signs == 1) | (signs == -1)).all()):
        raise InteropError(f"{signs_key} must hold only +1 and -1")


def dense_sketches(spec: ReferenceSpec) -> list[Rule]:
    """MMF: ``mcb.sketch{i}`` is ``(d, mm_dim)`` with one +-1 per row, at column ``h_j``."""
    mm_dim = spec.options["mm_dim"]
    rules = []
    for index, dim in enumerate(spec.input_dims):
        key = f"mcb.sketch{index + 1}"

        def load(tensors: Sequence[Tensor], key: str = key) -> list[Tensor]:
            matrix = tensors[0]
            per_row = (matrix != 0).sum(dim=1)
            bad = (per_row != 1).nonzero()
            if bad.numel():
                row = int(bad[0])
                raise InteropError(
                    f"{key} must have exactly one nonzero per row (a count sketch); row {row} has "
                    f"{int(per_row[row])}"
                )
            hashes = matrix.abs().argmax(dim=1)
            signs = matrix.gather(1, hashes[:, None]).squeeze(1)
            _check_sketch(key, hashes, key, signs, mm_dim)
            return [hashes, signs]

        def save(tensors: Sequence[Tensor]) -> list[Tensor]:
            hashes, signs = tensors
            matrix = signs.new_zeros(hashes.shape[0], mm_dim)
            return [matrix.scatter(1, hashes[:, None], signs[:, None])]

        rules.append(
            Rule((key,), ((dim, mm_dim),), (f"sketch_hashes_{index}", f"sketch_signs_{index}"), load, save)
        )
    return rules


def scaled(rule: Rule, factor: int) -> Rule:
    """MMF multiplies the pooled vector by ``mm_dim``; folded into the output weight here."""
    return replace(
        rule,
        load=lambda tensors: [tensors[0] * factor],
        save=lambda tensors: [tensors[0] / factor],
    )
