"""Benchmark cases: build a fusion, time it (and its reference formulation), count its cost.

Timing uses ``torch.utils.benchmark`` (``blocked_autorange``: enough runs for ``min_run_time`` seconds,
median and interquartile range over blocks). FLOPs are each fusion's closed form (forward; a forward +
backward pass counts three times the forward, the usual estimate); GFLOP/s are compared with the GEMM
peak measured in the same run at the same thread count and dtype.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from .. import create, get_fusion_class, list_fusions, registered_name
from ..analytics import count_parameters
from ..testing.tolerances import fusion_tolerance
from .arguments import check_inputs_fit
from .memory import peak_step_memory, saved_for_backward
from .presets import get_preset
from .reference import reference_for

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float64": torch.float64}
FORWARD_BACKWARD = "forward+backward"
PASSES = ("forward", FORWARD_BACKWARD)
PASS_ALIASES = {"backward": FORWARD_BACKWARD}
"""Former pass names, still accepted: ``backward`` always meant a forward and a backward pass."""
MODES = ("auto", "inference", "training")
# Outputs of the two formulations must agree to this relative error (bfloat16 rounds at 2^-8).


@dataclass(frozen=True)
class Case:
    """One measurement: a fusion at a setting, batch, dtype, pass and thread count."""

    fusion: str
    input_dims: tuple[int, ...]
    output_dim: int
    hyperparameters: dict[str, Any]
    batch: int
    dtype: str
    pass_name: str
    mode: str
    threads: int
    preset: str = "custom"

    @property
    def training(self) -> bool:
        return self.mode == "training" or (self.mode == "auto" and self.pass_name == FORWARD_BACKWARD)


def timed(fn: Callable[[], Any], threads: int, min_run_time: float) -> tuple[float, float]:
    """Median and interquartile range of ``fn()`` in seconds."""
    from torch.utils.benchmark import Timer

    measurement = Timer("fn()", globals={"fn": fn}, num_threads=threads).blocked_autorange(
        min_run_time=min_run_time
    )
    return measurement.median, measurement.iqr


def make_inputs(case: Case, requires_grad: bool, seed: int = 0) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    dtype = DTYPES[case.dtype]
    inputs = [torch.randn(case.batch, dim, generator=generator).to(dtype) for dim in case.input_dims]
    return [x.requires_grad_(requires_grad) for x in inputs]


def step_function(module: nn.Module, inputs: list[torch.Tensor], case: Case) -> Callable[[], Any]:
    """The timed step: a forward (in inference mode unless training), or a forward and a backward."""
    if case.pass_name == "forward":
        if case.training:
            return lambda: module(*inputs)

        def inference() -> Any:
            with torch.inference_mode():
                return module(*inputs)

        return inference
    with torch.no_grad():
        grad = torch.randn_like(module(*inputs))

    def forward_backward() -> None:
        for parameter in module.parameters():
            parameter.grad = None
        for x in inputs:
            x.grad = None
        module(*inputs).backward(grad)

    return forward_backward


def prepare(module: nn.Module, case: Case) -> tuple[Callable[[], Any], list[torch.Tensor]]:
    module.train(case.training)
    inputs = make_inputs(case, requires_grad=case.pass_name == FORWARD_BACKWARD)
    step = step_function(module, inputs, case)
    step()  # warm-up: lazy initialisation, oneDNN primitive caches
    return step, inputs


def memory(module: nn.Module, step: Callable[[], Any], inputs: list[torch.Tensor]) -> dict[str, float]:
    existing = [*module.parameters(), *module.buffers(), *inputs]
    return {
        "peak_mb": peak_step_memory(step, existing) / 2**20,
        "saved_mb": saved_for_backward(lambda: module(*inputs), existing) / 2**20,
    }


def measure_module(module: nn.Module, case: Case, min_run_time: float) -> dict[str, Any]:
    step, inputs = prepare(module, case)
    median, iqr = timed(step, case.threads, min_run_time)
    result: dict[str, Any] = {"median_ms": median * 1e3, "iqr_ms": iqr * 1e3}
    if case.pass_name == FORWARD_BACKWARD:
        result.update(memory(module, step, inputs))
    return result


def measure_side_by_side(
    module: nn.Module, reference: nn.Module, case: Case, min_run_time: float, rounds: int = 3
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Time both formulations in alternating rounds and keep each one's median round, so that a drift
    of the machine during the measurement (another job, the clock) falls on both alike."""
    ours, theirs = prepare(module, case), prepare(reference, case)
    results: list[list[tuple[float, float]]] = [[], []]
    for _ in range(rounds):
        for slot, (step, _) in enumerate((ours, theirs)):
            results[slot].append(timed(step, case.threads, min_run_time / rounds))
    rows = []
    for slot, (built, (step, inputs)) in enumerate(((module, ours), (reference, theirs))):
        median, iqr = sorted(results[slot])[rounds // 2]
        row: dict[str, Any] = {"median_ms": median * 1e3, "iqr_ms": iqr * 1e3}
        if case.pass_name == FORWARD_BACKWARD:
            row.update(memory(built, step, inputs))
        rows.append(row)
    return rows[0], rows[1]


def outputs_agree(module: nn.Module, reference: nn.Module, case: Case) -> tuple[float, bool]:
    """Largest difference of the two formulations' outputs, relative to the output's scale, and whether it
    is within the rounding bound of the fusion's dtype and sizes (`fusionlib.testing.tolerances`)."""
    inputs = make_inputs(case, requires_grad=False, seed=1)
    with torch.no_grad():
        ours, theirs = module.eval()(*inputs).float(), reference.eval()(*inputs).float()
    scale = theirs.abs().max().clamp_min(1e-30)
    error = float((ours - theirs).abs().max() / scale)
    return error, error <= fusion_tolerance(module, DTYPES[case.dtype]).bound


def run_case(
    case: Case, *, compare_naive: bool, min_run_time: float, peaks: dict[tuple[str, int], float]
) -> dict[str, Any]:
    """Measure one case; with ``compare_naive``, the reference formulation too, in the same process."""
    cls = get_fusion_class(case.fusion)
    torch.manual_seed(0)
    module = create(case.fusion, case.input_dims, case.output_dim, **case.hyperparameters).to(
        DTYPES[case.dtype]
    )
    check_output_shape(module, case, batch=2)  # two rows say it; the case's batch is timed next
    try:
        flops: int | None = cls.flops(
            case.input_dims, case.output_dim, batch=case.batch, **case.hyperparameters
        )
    except NotImplementedError:
        flops = None  # a fusion without a closed form: latency and memory only, no FLOP columns
    if flops is not None and case.pass_name == FORWARD_BACKWARD:
        flops *= 3
    row: dict[str, Any] = {
        "fusion": case.fusion,
        "preset": case.preset,
        "input_dims": "x".join(map(str, case.input_dims)),
        "output_dim": case.output_dim,
        "hyperparameters": json.loads(json.dumps(case.hyperparameters, sort_keys=True)),  # lists, not tuples
        "batch": case.batch,
        "dtype": case.dtype,
        "pass": case.pass_name,
        "mode": "training" if case.training else "inference",
        "threads": case.threads,
        "parameters": count_parameters(module),
        "gflop": None if flops is None else flops / 1e9,
    }
    reference = reference_for(module) if compare_naive else None
    naive: dict[str, Any] | None = None
    if reference is None:
        row.update(measure_module(module, case, min_run_time))
    else:
        error, agree = outputs_agree(module, reference, case)
        measured, naive = measure_side_by_side(module, reference, case, min_run_time)
        row.update(measured)
    row["gflops_per_s"] = None if flops is None else flops / (row["median_ms"] / 1e3) / 1e9
    peak = peaks.get((case.dtype, case.threads))
    row["peak_fraction"] = row["gflops_per_s"] / peak if peak and row["gflops_per_s"] is not None else None
    if naive is not None:
        row.update({f"naive_{key}": value for key, value in naive.items()})
        row["speedup"] = naive["median_ms"] / row["median_ms"]
        row["max_relative_difference"], row["outputs_match"] = error, agree
    return row


def check_output_shape(module: nn.Module, case: Case, batch: int | None = None) -> None:
    """``ValueError`` unless a forward of ``batch`` rows (the case's) gives ``(batch, output_dim)``: a
    fusion whose output has another shape would be timed doing something else than fusing."""
    rows = case.batch if batch is None else batch
    device = next(iter(module.parameters()), torch.empty(0)).device
    inputs = [torch.randn(rows, dim, dtype=DTYPES[case.dtype], device=device) for dim in case.input_dims]
    with torch.no_grad():
        out = module.eval()(*inputs)
    shape = tuple(getattr(out, "shape", ()))
    if shape != (rows, case.output_dim):
        raise ValueError(
            f"{case.fusion}: a batch of {rows} must give an output of shape {(rows, case.output_dim)} "
            f"((batch, output_dim)), got {shape if isinstance(out, torch.Tensor) else type(out).__name__}"
        )


def _check_on_meta(case: Case) -> None:
    """`check_output_shape` on the meta device, before any case runs (nothing is allocated); a fusion
    that cannot be built there is checked when its case runs instead."""
    try:
        module = create(case.fusion, case.input_dims, case.output_dim, **case.hyperparameters, device="meta")
    except (TypeError, ValueError, RuntimeError, NotImplementedError):
        return
    try:
        check_output_shape(module, case, batch=2)
    except (TypeError, RuntimeError, NotImplementedError):
        return  # the fusion does not run on meta tensors


def build_cases(
    fusions: Sequence[str] | None,
    preset: str | None,
    batches: Sequence[int],
    dtypes: Sequence[str],
    passes: Sequence[str],
    threads: Sequence[int],
    mode: str = "auto",
    input_dims: Sequence[int] | None = None,
    output_dim: int | None = None,
    hyperparameters: dict[str, Any] | None = None,
) -> tuple[list[Case], list[str]]:
    """Every combination of the arguments, and the fusions left out (with why).

    A hyperparameter ``"name.option"`` applies to the fusion ``name`` only (``"block.chunks": 10``); a
    plain ``"option"`` to every fusion.
    """
    passes = [PASS_ALIASES.get(p, p) for p in passes]
    for name, values, choices in (
        ("dtype", dtypes, DTYPES),
        ("pass", passes, PASSES),
        ("mode", [mode], MODES),
    ):
        for value in values:
            if value not in choices:
                raise ValueError(f"unknown {name} {value!r}; choose one of {list(choices)}")
    for name, sizes in (("batch", batches), ("threads", threads)):
        if not sizes or any(int(size) < 1 for size in sizes):
            raise ValueError(f"{name} sizes must be positive integers, got {list(sizes)}")
    settings = get_preset(preset) if preset else None
    # Aliases and class names become the registry's names: the results name each fusion one way.
    names = (
        list(dict.fromkeys(registered_name(get_fusion_class(n)) for n in fusions))
        if fusions
        else list_fusions()
    )
    common, per_fusion = split_hyperparameters(hyperparameters or {}, names)
    skipped = []
    cases = []
    for name in names:
        get_fusion_class(name)
        if settings and name in settings.unsupported:
            skipped.append(f"{name}: {settings.unsupported[name]}")
            continue
        dims = tuple(input_dims) if input_dims else (settings.input_dims if settings else (26, 256))
        out = output_dim or (settings.output_dim_for(name) if settings else 7)
        own = per_fusion.get(registered_name(get_fusion_class(name)), {})
        hp = {**(settings.hyperparameters(name) if settings else {}), **common, **own}
        try:  # every fusion's options are checked before the first case runs
            get_fusion_class(name).resolve_hyperparameters(dims, out, **hp)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{name} with {hp or 'its defaults'}: {error}") from None
        _check_on_meta(Case(name, dims, out, hp, 2, dtypes[0], passes[0], mode, 1, preset or "custom"))
        for batch in batches:
            check_inputs_fit(f"{name} at batch {batch}", int(batch) * sum(dims), DTYPES[dtypes[0]])
            for dtype in dtypes:
                for pass_name in passes:
                    for count in threads:
                        case = Case(
                            name,
                            dims,
                            out,
                            hp,
                            int(batch),
                            dtype,
                            pass_name,
                            mode,
                            int(count),
                            preset or "custom",
                        )
                        cases.append(case)
    return cases, skipped


def split_hyperparameters(
    hyperparameters: dict[str, Any], names: Sequence[str]
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The options for every fusion, and those for one (``"block.chunks"``), by canonical registry name;
    ``ValueError`` for a prefix that is not one of the fusions measured."""
    measured = {registered_name(get_fusion_class(name)) for name in names}
    common: dict[str, Any] = {}
    per_fusion: dict[str, dict[str, Any]] = {}
    for key, value in hyperparameters.items():
        if "." not in key:
            common[key] = value
            continue
        prefix, option = key.split(".", 1)
        fusion = registered_name(get_fusion_class(prefix))
        if fusion not in measured:
            raise ValueError(
                f"{key}: {prefix!r} is not among the fusions measured ({', '.join(sorted(measured))})"
            )
        per_fusion.setdefault(fusion, {})[option] = value
    return common, per_fusion


def iterate(cases: list[Case], progress: bool) -> Iterator[Case]:
    if not progress:
        yield from cases
        return
    try:
        from tqdm.auto import tqdm
    except ModuleNotFoundError:  # the bench extra brings tqdm; without it, no bar
        yield from cases
        return
    with tqdm(cases, desc="benchmarking", unit="case") as bar:
        for case in bar:
            bar.set_postfix_str(
                f"{case.fusion} b={case.batch} {case.pass_name} {case.dtype} t={case.threads}"
            )
            yield case
