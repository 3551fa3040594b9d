"""The skeleton's stages, and each fusion's forward generated from the stages it has.

``inputs -> projections -> activ_input -> dropout_input -> merge -> normalization -> dropout_pre_lin ->
linear_out -> activ_output -> dropout_output``: `build_stages` builds the ones a fusion's options fill
(by their roles, `fusionlib._roles`), and `forward_for` writes, once per *plan* (which stages exist,
how many inputs of which sizes, which hooks the class overrides), the straight-line code that runs
exactly those, as `dataclasses` writes ``__init__``: no call pays a branch for a stage its fusion lacks.

At batch 1 a call takes tens of microseconds, a module call about 1.5 us and an ``nn.Module`` attribute
read 0.3 us: so the generated code reads submodules from ``_modules`` (fresh on every call, so a swapped
or quantised layer is the one that runs), calls the projections' linears but not their container, runs
an activation as the torch function its module names, and inlines the commonest input check.
"""

from __future__ import annotations

import linecache
import os
from collections.abc import Callable
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from .functional import power_normalize
from .layers import InputProjections, activation, dropout, linear_call

__all__ = ["PLANNED_STAGES", "Plan", "build_stages", "forward_for", "plan_of"]

PLANNED_STAGES = frozenset(
    {"projections", "input_activation", "input_dropout", "pre_lin_dropout", "linear_out"}
    | {"output_activation", "output_dropout"}
)
"""The attributes whose presence a plan depends on: setting or deleting one re-plans the forward."""


class Plan(NamedTuple):
    """What one fusion's generated forward runs (hashable: the cache key of the code)."""

    input_dims: tuple[int, ...]
    projections: str  # "none", "shared" or "each"
    input_activation: bool
    input_dropout: bool
    normalization: str  # "none", "power" (the default, on) or "hook" (the class's own)
    pre_lin_dropout: bool
    linear_out: bool
    output_activation: bool
    output_dropout: bool
    own_input_stage: bool
    own_output_stage: bool
    own_check: bool


def build_stages(fusion: Any, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
    """The skeleton's stages of ``fusion``, from the options that fill its slots (by role)."""
    # In this order (projections, output layer, then the merge's own parameters), a seed gives the
    # weights it gave before the skeleton existed.
    value = fusion.slot_value
    width = fusion.projection_width()
    fusion.projections = (
        None
        if width is None
        else InputProjections(
            fusion.input_dims,
            width,
            shared=bool(value("shared_projection", False)),
            bias=bool(value("projection_bias", True)),
            device=device,
            dtype=dtype,
        )
    )
    merged = fusion.merged_width()
    fusion.linear_out = (
        None if merged is None else nn.Linear(merged, fusion.output_dim, device=device, dtype=dtype)
    )
    fusion.input_activation = activation(value("input_activation", None))
    fusion.input_dropout = dropout(value("input_dropout", 0.0))
    fusion.pre_lin_dropout = dropout(value("pre_output_dropout", 0.0))
    fusion.output_activation = activation(value("output_activation", None))
    fusion.output_dropout = dropout(value("output_dropout", 0.0))


def plan_of(fusion: Any, base: Any) -> Plan:
    """The plan of ``fusion``'s forward as it stands (``base``: `Fusion`, whose hooks are the defaults)."""
    cls = type(fusion)
    modules: dict[str, Any] = fusion._modules
    projections = modules.get("projections")
    if cls.normalization is not base.normalization:
        normalization = "hook"
    else:
        normalization = "power" if fusion.slot_value("normalization", False) else "none"
    return Plan(
        input_dims=tuple(fusion.input_dims),
        projections="none" if projections is None else "shared" if projections.shared else "each",
        input_activation=modules.get("input_activation") is not None,
        input_dropout=modules.get("input_dropout") is not None,
        normalization=normalization,
        pre_lin_dropout=modules.get("pre_lin_dropout") is not None,
        linear_out=modules.get("linear_out") is not None,
        output_activation=modules.get("output_activation") is not None,
        output_dropout=modules.get("output_dropout") is not None,
        own_input_stage=cls.input_stage is not base.input_stage,
        own_output_stage=cls.output_stage is not base.output_stage,
        own_check=cls.check_inputs is not base.check_inputs,
    )


class _Forwards(dict[tuple[Plan, bool], Callable[[Any, tuple[Any, ...]], Tensor]]):
    """The generated code by (plan, checked); a plan met for the first time is written on lookup."""

    def __missing__(self, key: tuple[Plan, bool]) -> Callable[[Any, tuple[Any, ...]], Tensor]:
        plan, checked = key
        function = _generate(plan, checked)
        self[key] = function
        return function


_FORWARDS = _Forwards()


def forward_for(plan: Plan, *, checked: bool) -> Callable[[Any, tuple[Any, ...]], Tensor]:
    """``function(fusion, inputs) -> output`` for fusions of this plan; ``checked``: it checks the inputs
    first (the forward), else they were checked already (`Fusion.fusion_forward`)."""
    return _FORWARDS[plan, checked]


_PACKAGE = os.path.dirname(os.path.abspath(__file__))


def _generate(plan: Plan, checked: bool) -> Callable[[Any, tuple[Any, ...]], Tensor]:
    source = "\n".join(_source(plan, checked)) + "\n"
    # A file name inside the package: warnings raised below it are attributed to the user's code
    # (fusionlib._warnings), and tracebacks show these lines (linecache).
    filename = os.path.join(_PACKAGE, f"<generated forward {len(_FORWARDS)}>")
    linecache.cache[filename] = (len(source), None, source.splitlines(keepends=True), filename)
    namespace: dict[str, Any] = {
        "Tensor": Tensor,
        "power_normalize": power_normalize,
        "linear_call": linear_call,
    }
    exec(compile(source, filename, "exec"), namespace)
    function: Callable[[Any, tuple[Any, ...]], Tensor] = namespace["run"]
    return function


def _source(plan: Plan, checked: bool) -> list[str]:
    count = len(plan.input_dims)
    names = [f"x{i}" for i in range(count)]
    unpack = f"{', '.join(names)}{',' if count == 1 else ''} = inputs"
    lines = ["def run(fusion, inputs):"]
    if checked:
        lines += _check_source(plan, names)
    lines += [f"    {unpack}", "    modules = fusion._modules"]
    if plan.own_input_stage:
        lines.append(f"    projected = fusion.input_stage(({', '.join(names)},))")
    else:
        current = names
        if plan.projections == "shared":
            lines.append('    linear = modules["projections"]._modules["linears"]._modules["0"]')
            lines += [f"    p{i} = linear_call(linear, {x})" for i, x in enumerate(names)]
            current = [f"p{i}" for i in range(count)]
        elif plan.projections == "each":
            lines.append('    linears = modules["projections"]._modules["linears"]._modules')
            lines += [f'    p{i} = linear_call(linears["{i}"], {x})' for i, x in enumerate(names)]
            current = [f"p{i}" for i in range(count)]
        if plan.input_activation:
            lines.append('    function = modules["input_activation"].function')
            lines += [f"    a{i} = function({x})" for i, x in enumerate(current)]
            current = [f"a{i}" for i in range(count)]
        if plan.input_dropout:
            lines.append('    drop = modules["input_dropout"]')
            lines += [f"    d{i} = drop({x})" for i, x in enumerate(current)]
            current = [f"d{i}" for i in range(count)]
        lines.append(f"    projected = [{', '.join(current)}]")
    lines.append("    fused = fusion.merge(projected)")
    if plan.own_output_stage:
        lines.append("    return fusion.output_stage(fused)")
        return lines
    if plan.normalization == "hook":
        lines.append("    fused = fusion.normalization(fused)")
    elif plan.normalization == "power":
        lines.append("    fused = power_normalize(fused)")
    stages = [
        (plan.pre_lin_dropout, 'modules["pre_lin_dropout"](fused)'),
        (plan.linear_out, 'linear_call(modules["linear_out"], fused)'),
        (plan.output_activation, 'modules["output_activation"].function(fused)'),
        (plan.output_dropout, 'modules["output_dropout"](fused)'),
    ]
    lines += [f"    fused = {call}" for present, call in stages if present]
    lines.append("    return fused")
    return lines


def _check_source(plan: Plan, names: list[str]) -> list[str]:
    """The input check: ``fusion.check_inputs`` where the class has its own, else the commonest valid
    call (tensors whose last dims match and whose leading dims are equal) inline, anything else through
    `Fusion.check_each`, which names what is wrong."""
    count = len(names)
    lines = [
        f"    if len(inputs) != {count} or not isinstance(inputs[0], Tensor):",
        "        inputs = fusion.checked_inputs(inputs)",
    ]
    if plan.own_check:
        lines += ["    else:", "        fusion.check_inputs(inputs)"]
        return lines
    tensors = " and ".join(f"isinstance(inputs[{i}], Tensor)" for i in range(1, count)) or "True"
    lines += [f"    elif not ({tensors}):", "        fusion.check_each(inputs)", "    else:"]
    lines += [f"        s{i} = inputs[{i}].shape" for i in range(count)]
    # 2-D inputs compare by index (slicing a torch.Size costs 0.3 us a slice); others as sequences.
    flat = [f"len(s{i}) == 2" for i in range(count)]
    flat += [f"s{i}[1] == {dim}" for i, dim in enumerate(plan.input_dims)]
    flat += [f"s{i}[0] == s0[0]" for i in range(1, count)]
    general = [f"s{i} and s{i}[-1] == {dim}" for i, dim in enumerate(plan.input_dims)]
    general += [f"s{i}[:-1] == s0[:-1]" for i in range(1, count)]
    lines += [
        f"        if not ({' and '.join(flat)}) and not ({' and '.join(general)}):",
        "            fusion.check_each(inputs)",
    ]
    return lines
