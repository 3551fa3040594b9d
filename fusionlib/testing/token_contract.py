"""The contract of a token module: what masks must guarantee, checked on any module that fuses or pools
token sets (fusionlib's own and a user's).

``assert_token_contract(module, spec)`` runs, in float64:

- **padding changes nothing**: random values, then NaN, in every padded token give the same outputs
  and the same parameter gradients, bit for bit, and zero gradient to the padded values (a module that
  projects its tokens before zeroing the padding passes NaN into its weights' gradients);
- **integer masks**: 0/1 integer masks give what bool masks give;
- **each row as if alone**: a row's outputs equal those of the same row cut to its real tokens and
  called without masks (within float64 rounding);

The batch pads rows at the end, in the first slot and in the middle, so that a module that reads a mask
as a length (right padding only) fails as one that ignores it does.
- **empty rows**: a row whose tokens of one set are all padding gives finite outputs and gradients;
- **maps** (where the spec can read them): each sums to 1 or 0 over its last axis and is 0 on padding.

A spec says how to call the module: the widths of its token sets, a function ``call(module, sets, masks)``
returning its output (or a tuple of outputs), and for each output the set whose tokens its second-to-last
axis enumerates (``None`` for a pooled output).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["TokenSpec", "assert_token_contract"]

Call = Callable[[nn.Module, list[Tensor], list[Tensor | None]], Any]


@dataclass(frozen=True)
class TokenSpec:
    """How the contract calls a token module.

    Attributes:
        widths: the token width of each set the module takes.
        call: ``call(module, sets, masks) -> output or tuple of outputs``; ``masks[i]`` is ``(B, T_i)``
            or ``None``.
        token_axes: for each output, the index of the set whose tokens its axis ``-2`` enumerates (padded
            positions there must be exactly 0), ``None`` for an output pooled over tokens, or a tuple of
            set indices for its last axes (attention maps ``(B, G, N, M)``: ``(0, 1)``).
        maps: optionally ``maps(module, sets, masks) -> (B, ..., T_last)`` attention weights over the set
            ``maps_over``.
        maps_over: the set the maps' last axis enumerates.
        lengths: the token counts used (one per set; the contract pads each row differently).
    """

    widths: tuple[int, ...]
    call: Call
    token_axes: tuple[int | tuple[int, ...] | None, ...]
    maps: Call | None = None
    maps_over: int = 0
    lengths: tuple[int, ...] = field(default=())


def _outputs(result: Any) -> tuple[Tensor, ...]:
    return tuple(result) if isinstance(result, (tuple, list)) else (result,)


ROWS = 4


def _row_masks(count: int) -> Tensor:
    """``(ROWS, count)``: all real; padding at the end; a single real token; padding in the first slot
    and every third one after it (in the middle of the row)."""
    positions = torch.arange(count)
    scattered = positions % 3 != 0 if count > 1 else torch.ones(1, dtype=torch.bool)
    return torch.stack([positions < count, positions < max(1, count // 2), positions < 1, scattered])


def _batch(spec: TokenSpec, seed: int) -> tuple[list[Tensor], list[Tensor]]:
    """`ROWS` rows of each set, padded as `_row_masks` pads them."""
    generator = torch.Generator().manual_seed(seed)
    lengths = spec.lengths or tuple(5 + i for i in range(len(spec.widths)))
    sets = [
        torch.randn(ROWS, n, d, dtype=torch.float64, generator=generator)
        for n, d in zip(lengths, spec.widths)
    ]
    return sets, [_row_masks(n) for n in lengths]


def _parameter_gradients(module: nn.Module, outputs: tuple[Tensor, ...]) -> dict[str, Tensor]:
    """The gradient of the outputs' sum with respect to each parameter (zeros where none flows)."""
    parameters = {name: p for name, p in module.named_parameters() if p.requires_grad}
    total = sum(out.sum() for out in outputs if out.requires_grad)
    if not parameters or not isinstance(total, Tensor):
        return {}
    grads = torch.autograd.grad(total, list(parameters.values()), allow_unused=True, retain_graph=True)
    return {name: torch.zeros_like(p) if g is None else g for (name, p), g in zip(parameters.items(), grads)}


def _check_padding_invariance(module: nn.Module, spec: TokenSpec) -> None:
    sets, masks = _batch(spec, 1)
    clean = _outputs(spec.call(module, sets, list(masks)))
    clean_gradients = _parameter_gradients(module, clean)
    for poison in (1e6, float("nan")):
        poisoned = [torch.where(m[..., None], x, poison).requires_grad_() for x, m in zip(sets, masks)]
        outputs = _outputs(spec.call(module, poisoned, list(masks)))
        for index, (got, expected) in enumerate(zip(outputs, clean)):
            if not torch.equal(got, expected):
                raise AssertionError(
                    f"output {index} changed when the padding held {poison}: padding must change nothing"
                )
        for name, gradient in _parameter_gradients(module, outputs).items():
            if not torch.equal(gradient, clean_gradients[name]):
                raise AssertionError(
                    f"parameter {name!r} got another gradient when the padding held {poison}: padding must "
                    "reach no weight (zero it before it is projected)"
                )
        total = sum(out.sum() for out in outputs if out.requires_grad)
        if isinstance(total, Tensor):
            total.backward()
            for index, (x, m) in enumerate(zip(poisoned, masks)):
                if x.grad is not None and not (x.grad[~m] == 0).all():
                    raise AssertionError(f"set {index}: padded tokens got a gradient; it must be exactly 0")
    for index, (out, axes) in enumerate(zip(clean, spec.token_axes)):
        if axes is not None and not (out.masked_select(~_real(out, axes, masks)) == 0).all():
            raise AssertionError(
                f"output {index}: positions of padded tokens (sets {axes}) must be exactly 0"
            )


def _axes(axes: int | tuple[int, ...] | None) -> tuple[int, ...]:
    """The sets enumerated by an output's last axes: ``2`` is axis -2 alone (a token axis, then features)."""
    if axes is None:
        return ()
    return (axes,) if isinstance(axes, int) else tuple(axes)


def _real(out: Tensor, axes: int | tuple[int, ...] | None, masks: list[Tensor]) -> Tensor:
    """``out``'s shape, True where every token the position belongs to is real."""
    sets = _axes(axes)
    offset = 1 if isinstance(axes, int) else 0  # an int names axis -2: the features follow
    real = torch.ones_like(out, dtype=torch.bool)
    for position, index in enumerate(sets):
        axis = out.dim() - offset - len(sets) + position
        shape = [1] * out.dim()
        shape[0], shape[axis] = masks[index].shape
        real = real & masks[index].view(shape)
    return real


def _cut(out: Tensor, axes: int | tuple[int, ...] | None, real: list[Tensor]) -> Tensor:
    """``out`` at the real tokens only, ``real[i]`` the positions of set ``i``'s real tokens."""
    sets = _axes(axes)
    offset = 1 if isinstance(axes, int) else 0
    for position, index in enumerate(sets):
        out = out.index_select(out.dim() - offset - len(sets) + position, real[index])
    return out


def _check_integer_masks(module: nn.Module, spec: TokenSpec) -> None:
    sets, masks = _batch(spec, 2)
    expected = _outputs(spec.call(module, sets, list(masks)))
    got = _outputs(spec.call(module, sets, [m.long() for m in masks]))
    for index, (a, b) in enumerate(zip(got, expected)):
        if not torch.equal(a, b):
            raise AssertionError(f"output {index}: 0/1 integer masks must mean what bool masks mean")


def _check_rows_alone(module: nn.Module, spec: TokenSpec) -> None:
    sets, masks = _batch(spec, 3)
    batched = _outputs(spec.call(module, sets, list(masks)))
    for row in range(ROWS):
        real = [m[row].nonzero().flatten() for m in masks]
        alone = _outputs(
            spec.call(module, [x[row : row + 1, r] for x, r in zip(sets, real)], [None] * len(sets))
        )
        for index, (out, single, axes) in enumerate(zip(batched, alone, spec.token_axes)):
            part = _cut(out[row : row + 1], axes, real)
            # float64, the same operations on fewer tokens: a few units of 2^-52 on values of order 1.
            if not torch.allclose(part, single, rtol=1e-9, atol=1e-9):
                difference = (part - single).abs().max().item()
                raise AssertionError(
                    f"output {index}, row {row} differs from the row alone without its padding by {difference:.3g}"
                )


def _check_empty_rows(module: nn.Module, spec: TokenSpec) -> None:
    for empty in range(len(spec.widths)):
        sets, masks = _batch(spec, 4)
        masks[empty] = torch.zeros_like(masks[empty])
        sets = [x.requires_grad_() for x in sets]
        outputs = _outputs(spec.call(module, sets, list(masks)))
        for index, out in enumerate(outputs):
            if not torch.isfinite(out).all():
                raise AssertionError(f"output {index} is not finite when set {empty} has no real token")
        total = sum(out.sum() for out in outputs)
        if isinstance(total, Tensor) and total.requires_grad:
            total.backward()
            for x in sets:
                if x.grad is not None and not torch.isfinite(x.grad).all():
                    raise AssertionError(f"gradients are not finite when set {empty} has no real token")


def _check_maps(module: nn.Module, spec: TokenSpec) -> None:
    if spec.maps is None:
        return
    sets, masks = _batch(spec, 5)
    maps = spec.maps(module, sets, list(masks))
    over = masks[spec.maps_over]
    expand = over.view(over.shape[0], *([1] * (maps.dim() - 2)), over.shape[-1])
    if not (maps.masked_select(~expand.expand_as(maps)) == 0).all():
        raise AssertionError("attention maps must be exactly 0 on padded tokens")
    sums = maps.sum(-1)
    if not ((sums - 1).abs().lt(1e-9) | sums.abs().lt(1e-12)).all():
        raise AssertionError(
            "each attention map must sum to 1 over the real tokens (or to 0 where none is real)"
        )


CHECKS = {
    "padding_invariance": _check_padding_invariance,
    "integer_masks": _check_integer_masks,
    "rows_alone": _check_rows_alone,
    "empty_rows": _check_empty_rows,
    "maps": _check_maps,
}


def assert_token_contract(module: nn.Module, spec: TokenSpec, *, skip: Sequence[str] = ()) -> None:
    """Run every check on a float64 copy of ``module`` in eval mode; ``AssertionError`` naming the first
    that fails. ``skip`` names checks to leave out (`CHECKS`)."""
    unknown = sorted(set(skip) - set(CHECKS))
    if unknown:
        raise ValueError(f"assert_token_contract: unknown checks in skip: {unknown}; known: {sorted(CHECKS)}")
    module = copy.deepcopy(module).double().eval()
    for name, check in CHECKS.items():
        if name not in skip:
            check(module, spec)
