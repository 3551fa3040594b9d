"""State-dict conversion in both directions, all-or-nothing: every problem is reported, nothing half-loads."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from torch import Tensor

from .errors import InteropError
from .layouts import Rule, layout
from .options import ReferenceSpec

__all__ = ["check_state_dict", "fusionlib_to_reference", "reference_to_fusionlib", "split_prefix"]


def check_state_dict(state_dict: Any) -> Mapping[str, Tensor]:
    """``state_dict`` if it is a mapping whose keys are all strings (``InteropError`` naming the first
    key that is not)."""
    if not isinstance(state_dict, Mapping):
        raise InteropError(
            f"state_dict must be a mapping of names to tensors, got {type(state_dict).__name__}"
        )
    for key in state_dict:
        if not isinstance(key, str):
            raise InteropError(
                f"state_dict keys must be strings (parameter names), got the {type(key).__name__} key {key!r}"
            )
    return state_dict


def split_prefix(state_dict: Mapping[str, Tensor], prefix: str) -> dict[str, Tensor]:
    """The entries under ``prefix``, with the prefix removed."""
    state_dict = check_state_dict(state_dict)
    return {key[len(prefix) :]: value for key, value in state_dict.items() if key.startswith(prefix)}


def _replace_prefixed(
    state_dict: Mapping[str, Tensor], prefix: str, converted: Mapping[str, Tensor]
) -> dict[str, Tensor]:
    """``state_dict`` with its entries under ``prefix`` replaced by ``converted``, at the same position."""
    out: dict[str, Tensor] = {}
    placed = False
    for key, value in state_dict.items():
        if not key.startswith(prefix):
            out[key] = value
        elif not placed:
            out.update((prefix + name, tensor) for name, tensor in converted.items())
            placed = True
    return out


def _describe(spec: ReferenceSpec) -> str:
    options = ", ".join(f"{k}={v!r}" for k, v in spec.reference_options().items() if k != "type")
    return f"{spec.dialect.title} {spec.ref.class_name}({options})"


def _problems(rules: Iterable[Rule], state: Mapping[str, Tensor], prefix: str) -> list[str]:
    expected: dict[str, tuple[tuple[int, ...], bool]] = {}
    for rule in rules:
        for key, shape in zip(rule.reference, rule.shapes):
            expected[key] = (shape, key in rule.integer)
    problems = [f"missing key {prefix + key!r}" for key in expected if key not in state]
    problems += [f"unexpected key {prefix + key!r}" for key in state if key not in expected]
    for key, (shape, integer) in expected.items():
        if key not in state:
            continue
        tensor = state[key]
        if not isinstance(tensor, Tensor):
            problems.append(f"{prefix + key!r} must be a Tensor, got {type(tensor).__name__}")
        elif tuple(tensor.shape) != shape:
            problems.append(f"{prefix + key!r} has shape {tuple(tensor.shape)}; the options give {shape}")
        elif integer and (tensor.is_floating_point() or tensor.is_complex()):
            problems.append(f"{prefix + key!r} must hold integer indices, got dtype {tensor.dtype}")
        elif not integer and not tensor.is_floating_point():
            problems.append(f"{prefix + key!r} must be floating point, got dtype {tensor.dtype}")
    return problems


def reference_to_fusionlib(
    spec: ReferenceSpec, state_dict: Mapping[str, Tensor], prefix: str = ""
) -> dict[str, Tensor]:
    """A reference state dict in fusionlib's layout; entries outside ``prefix`` pass through unchanged."""
    own = split_prefix(state_dict, prefix)
    rules = layout(spec)
    problems = _problems(rules, own, prefix)
    if problems:
        listed = "\n  - ".join(problems)
        raise InteropError(f"the state dict does not match {_describe(spec)}:\n  - {listed}")
    converted: dict[str, Tensor] = {}
    for rule in rules:
        tensors = rule.load([own[key] for key in rule.reference])
        converted.update(zip(rule.targets, tensors))
    return _replace_prefixed(state_dict, prefix, converted)


def fusionlib_to_reference(
    spec: ReferenceSpec, state_dict: Mapping[str, Tensor], prefix: str = ""
) -> dict[str, Tensor]:
    """A fusionlib state dict in the reference layout; entries outside ``prefix`` pass through unchanged."""
    own = split_prefix(state_dict, prefix)
    rules = layout(spec)
    targets = [target for rule in rules for target in rule.targets]
    missing = [prefix + key for key in targets if key not in own]
    unexpected = [prefix + key for key in own if key not in set(targets)]
    if missing or unexpected:
        raise InteropError(
            f"the state dict is not that of this fusion ({spec.fusion_name}): missing keys {missing}, "
            f"unexpected keys {unexpected}"
        )
    converted: dict[str, Tensor] = {}
    for rule in rules:
        if rule.targets:
            converted.update(zip(rule.reference, rule.save([own[key] for key in rule.targets])))
    return _replace_prefixed(state_dict, prefix, converted)
