"""``assert_fusion_contract``: the generic checks every fusion must pass, usable on users' own fusions."""

from __future__ import annotations

import copy
import inspect
import io
import json
import pickle
import types
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from .. import Fusion, create, registered_name
from ..analytics import count_parameters
from ._inputs import make_inputs
from .tolerances import fusion_tolerance

__all__ = ["CHECKS", "assert_fusion_contract"]

# Any: the checks read attributes (input_dims, output_dim, config) that a bare nn.Module does not declare.
Factory = Callable[..., Any]


def _close(
    fusion: Any, actual: Tensor, expected: Tensor, what: str, *, computed_in: torch.dtype | None = None
) -> None:
    """Two roundings of the fusion's formula (another batch shape, compiled code, another dtype) agree
    within the bound that the less precise side's dtype (or ``computed_in``, autocast's) and the fusion's
    sizes give (`fusionlib.testing.tolerances`)."""
    __tracebackhide__ = True
    dtype = (
        actual.dtype if torch.finfo(actual.dtype).eps > torch.finfo(expected.dtype).eps else expected.dtype
    )
    dtype = computed_in or dtype
    fusion_tolerance(fusion, dtype).assert_close(actual.to(expected.dtype), expected, what)


def _same(actual: Tensor, expected: Tensor, what: str) -> None:
    """The same computation repeated (a round trip, the same call twice): bit for bit."""
    __tracebackhide__ = True
    assert torch.equal(actual, expected), f"{what}: the outputs differ (they must be the same bit for bit)"


def _eval(module: Any) -> Any:
    return module.eval()


def _accepts(factory: Factory, keyword: str) -> bool:
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # a callable without a signature: assume it takes the keywords
        return True
    return any(
        p.kind is p.VAR_KEYWORD or (p.name == keyword and p.kind is not p.POSITIONAL_ONLY) for p in parameters
    )


def build(
    factory: Factory, *, device: torch.device | str | None = None, dtype: torch.dtype | None = None
) -> Any:
    """``factory(device=..., dtype=...)``, or for a factory that takes no such keyword the same fusion
    built under ``torch.device(device)`` and converted with ``.to(dtype)``."""
    kwargs: dict[str, Any] = {}
    if device is not None and _accepts(factory, "device"):
        kwargs["device"] = device
    if dtype is not None and _accepts(factory, "dtype"):
        kwargs["dtype"] = dtype
    if device is not None and "device" not in kwargs:
        with torch.device(device):
            fusion = factory(**kwargs)
    else:
        fusion = factory(**kwargs)
    if dtype is not None and "dtype" not in kwargs:
        fusion = fusion.to(dtype)
    return fusion


def check_attributes(factory: Factory) -> None:
    """``input_dims`` is a tuple of ints (two or more) and ``output_dim`` an int."""
    fusion = factory()
    dims = getattr(fusion, "input_dims", None)
    assert isinstance(dims, tuple) and len(dims) >= 2, (
        f"input_dims must be a tuple of >= 2 ints, got {dims!r}"
    )
    assert all(isinstance(d, int) for d in dims), f"input_dims must hold ints, got {dims!r}"
    assert isinstance(getattr(fusion, "output_dim", None), int), "output_dim must be an int"


def check_shapes_and_broadcasting(factory: Factory) -> None:
    """Output shapes for 0-3 leading dims, broadcasting against explicit expansion, batch consistency.

    Computed in float64: a batch and its rows run other kernels, whose roundings differ, and float64 keeps
    that far below any broadcasting mistake (float32's rounding is the 'dtypes' check's concern)."""
    fusion = _eval(build(factory, dtype=torch.float64))
    n, out_dim = len(fusion.input_dims), fusion.output_dim

    def inputs_of(shapes: Any, seed: int) -> list[Tensor]:
        return make_inputs(fusion, shapes, seed=seed, dtype=torch.float64)

    with torch.no_grad():
        for leading in [(), (5,), (2, 3), (2, 1, 3)]:
            inputs = inputs_of(leading, len(leading))
            originals = [x.clone() for x in inputs]
            out = fusion(*inputs)
            assert out.shape == (*leading, out_dim), f"leading {leading}: got output shape {tuple(out.shape)}"
            for x, original in zip(inputs, originals):
                assert torch.equal(x, original), "the fusion modified its input in place"
        # (B, N, d_0) with (B, 1, d_i) broadcasts to (B, N, output_dim), as if expanded.
        inputs = inputs_of([(2, 4)] + [(2, 1)] * (n - 1), 7)
        out = fusion(*inputs)
        assert out.shape == (2, 4, out_dim), f"broadcast (2, 4) with (2, 1): got {tuple(out.shape)}"
        expanded = [x.expand(2, 4, x.shape[-1]) for x in inputs]
        _close(fusion, out, fusion(*expanded), "broadcast output differs from the expanded inputs' output")
        # An unbatched input beside batched ones broadcasts too.
        mixed = inputs_of([(3,)] + [()] * (n - 1), 8)
        out = fusion(*mixed)
        assert out.shape == (3, out_dim), f"(3, d_0) with unbatched others: got {tuple(out.shape)}"
        for row in range(3):
            _close(fusion, out[row], fusion(mixed[0][row], *mixed[1:]), f"row {row} of a broadcast batch")
        # Batch consistency: each row alone gives the same values as in the batch.
        batch = inputs_of((4,), 9)
        out = fusion(*batch)
        for row in range(4):
            _close(fusion, out[row], fusion(*(x[row] for x in batch)), f"batch row {row} computed alone")


def check_input_errors(factory: Factory) -> None:
    """Wrong number of inputs, wrong last dimension and non-broadcasting leading dims raise ValueError."""
    fusion = _eval(factory())
    dims = fusion.input_dims
    inputs = make_inputs(fusion, (2,))
    for count in (len(dims) - 1, len(dims) + 1):
        wrong = (inputs + inputs)[:count]
        _expect_value_error(fusion, wrong, f"expected {len(dims)} inputs")
    names = getattr(fusion, "input_names", None)
    for index, dim in enumerate(dims):
        wrong = list(inputs)
        wrong[index] = torch.randn(2, dim + 1)
        label = index if names is None else repr(names[index])
        _expect_value_error(fusion, wrong, f"input {label} must have last dimension {dim}")
    leading = make_inputs(fusion, [(2, 3)] + [(4,)] * (len(dims) - 1))
    _expect_value_error(fusion, leading, "broadcast")


def check_named_inputs(factory: Factory) -> None:
    """Inputs declared by name (``input_names``) are taken by mapping and by keyword in any order, bit for
    bit the positional call, and an unknown name is a ValueError naming it; a fusion without names refuses
    a mapping (TypeError) rather than reading it in some order."""
    fusion = _eval(factory())
    inputs = make_inputs(fusion, (3,))
    names = getattr(fusion, "input_names", None)
    if names is None:
        try:
            fusion({str(index): x for index, x in enumerate(inputs)})
        except TypeError:
            return
        raise AssertionError("a fusion declared without names accepted its inputs as a mapping")
    expected = fusion(*inputs)
    backwards = dict(reversed(list(zip(names, inputs))))
    _same(fusion(backwards), expected, "a call by mapping, in reversed order")
    if all(name.isidentifier() for name in names):
        _same(fusion(**backwards), expected, "a call by keyword, in reversed order")
    unknown = "_".join(names) + "_unknown"
    try:
        fusion({**backwards, unknown: inputs[0]})
    except ValueError as error:
        assert repr(unknown) in str(error), f"the error of an unknown input does not name it: {error}"
    else:
        raise AssertionError(f"an unknown input {unknown!r} was accepted")


def check_empty_batch(factory: Factory) -> None:
    """A batch of 0 rows gives ``(0, output_dim)``, and its backward runs."""
    fusion = _eval(factory())
    inputs = make_inputs(fusion, (0,), requires_grad=True)
    out = fusion(*inputs)
    assert out.shape == (0, fusion.output_dim), f"a batch of 0 gave output shape {tuple(out.shape)}"
    out.sum().backward()
    for index, x in enumerate(inputs):
        assert x.grad is not None and x.grad.shape == x.shape, (
            f"input {index} of a batch of 0 has no gradient"
        )


def check_input_dtypes(factory: Factory) -> None:
    """Inputs of another dtype than the fusion's (float64, int64 into float32) are refused, not silently
    cast or truncated."""
    fusion = _eval(factory())
    inputs = make_inputs(fusion, (2,))
    for wrong in (torch.float64, torch.int64):
        mixed = [x.to(wrong) for x in inputs]
        try:
            with torch.no_grad():
                out = fusion(*mixed)
        except (TypeError, ValueError, RuntimeError):
            continue
        raise AssertionError(
            f"{wrong} inputs into a float32 fusion were accepted (output {out.dtype}); refuse them with a "
            "TypeError naming the input and both dtypes"
        )


def _expect_value_error(fusion: Callable[..., Any], inputs: Sequence[Tensor], fragment: str) -> None:
    __tracebackhide__ = True
    try:
        fusion(*inputs)
    except ValueError as error:
        assert fragment in str(error), f"error message {str(error)!r} should contain {fragment!r}"
        return
    raise AssertionError(
        f"expected ValueError containing {fragment!r} for shapes {[tuple(x.shape) for x in inputs]}"
    )


def check_dtypes(factory: Factory) -> None:
    """float64 and bfloat16 reach every parameter and buffer and give outputs close to float32's."""
    reference = _eval(factory())
    inputs = make_inputs(reference, (3,))
    with torch.no_grad():
        expected = reference(*inputs)
        for dtype in (torch.float64, torch.bfloat16):
            fusion = _eval(build(factory, dtype=dtype))
            for name, tensor in [*fusion.named_parameters(), *fusion.named_buffers()]:
                if tensor.is_floating_point():
                    assert tensor.dtype == dtype, f"{name} is {tensor.dtype}, expected {dtype}"
            fusion.load_state_dict(reference.state_dict())
            out = fusion(*(x.to(dtype) for x in inputs))
            assert out.dtype == dtype, f"output is {out.dtype} for a {dtype} fusion"
            _close(fusion, out, expected, f"{dtype} output against float32")


def check_meta_device(factory: Factory) -> None:
    """Construction on the meta device allocates nothing and the forward gives meta outputs."""
    fusion = _eval(build(factory, device="meta"))
    for name, tensor in [*fusion.named_parameters(), *fusion.named_buffers()]:
        assert tensor.is_meta, f"{name} is on {tensor.device}, expected meta"
    out = fusion(*make_inputs(fusion, (2,), device="meta"))
    assert out.is_meta and out.shape == (2, fusion.output_dim), f"meta forward gave {out.shape}"


def check_repr(factory: Factory) -> None:
    """``extra_repr`` names the sizes, so ``repr`` tells how the fusion was built."""
    fusion = factory()
    extra = fusion.extra_repr()
    assert extra, "extra_repr() is empty"
    assert str(fusion.output_dim) in extra and str(fusion.input_dims[0]) in extra, (
        f"extra_repr() should name input_dims and output_dim, got {extra!r}"
    )
    assert repr(fusion).startswith(type(fusion).__name__), "repr should start with the class name"


def check_serialization(factory: Factory) -> None:
    """pickle, ``state_dict`` and (for registered fusions) ``config`` round trips keep the outputs."""
    fusion = _eval(factory())
    inputs = make_inputs(fusion, (3,))
    with torch.no_grad():
        expected = fusion(*inputs)
        _same(_eval(pickle.loads(pickle.dumps(fusion)))(*inputs), expected, "after a pickle round trip")
        buffer = io.BytesIO()
        torch.save(fusion.state_dict(), buffer)
        buffer.seek(0)
        with torch.random.fork_rng():
            torch.manual_seed(12345)
            other = _eval(factory())
        other.load_state_dict(torch.load(buffer, weights_only=True))
        _same(other(*inputs), expected, "after a state_dict round trip into a new fusion")
        if hasattr(fusion, "config"):
            if isinstance(fusion, Fusion):
                try:
                    registered_name(type(fusion))
                except ValueError as error:
                    raise AssertionError(
                        f"{error}; or skip the 'serialization' check for a fusion that is not meant to be "
                        "rebuilt from its config"
                    ) from None
            config = json.loads(json.dumps(fusion.config()))
            rebuilt = _eval(create(**config))
            rebuilt.load_state_dict(fusion.state_dict())
            _same(rebuilt(*inputs), expected, "after a config() round trip through fusionlib.create")


def check_gradients(factory: Factory) -> None:
    """Every trainable parameter and every input receive a finite, non-zero gradient. A fusion built with
    ``missing_inputs=True`` gets a batch where each input is absent from some samples, so that what
    stands in for an absent input (a learned placeholder) is trained too."""
    fusion = factory().train()
    inputs = make_inputs(fusion, (32,), requires_grad=True)
    out = _training_call(fusion, inputs)
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(1))
    (out * weights).sum().backward()
    # A parameter the math makes gradient-free (a softmax's shift) gets rounding: within a small fraction of
    # the largest gradient. One that is not gradient-free would get a gradient of that gradient's order.
    invariant = set(getattr(fusion, "zero_gradient_parameters", ()))
    grads = [p.grad for p in fusion.parameters() if p.requires_grad and p.grad is not None]
    scale = max((float(g.abs().max()) for g in grads), default=0.0)
    for name, parameter in fusion.named_parameters():
        if parameter.requires_grad:
            assert parameter.grad is not None, f"parameter {name} received no gradient"
            assert torch.isfinite(parameter.grad).all(), f"parameter {name} has a non-finite gradient"
            if name in invariant:
                largest = float(parameter.grad.abs().max())
                assert largest <= 1e-4 * scale, (
                    f"parameter {name} is declared gradient-free (zero_gradient_parameters) but received a "
                    f"gradient of {largest:.3g} against the largest {scale:.3g}"
                )
            else:
                assert parameter.grad.abs().sum() > 0, f"parameter {name} received an all-zero gradient"
    for index, x in enumerate(inputs):
        assert x.grad is not None and torch.isfinite(x.grad).all(), f"input {index} has no finite gradient"


def _training_call(fusion: Any, inputs: Sequence[Tensor]) -> Any:
    """``fusion(*inputs)``; for a fusion built with ``missing_inputs=True``, with each input absent from
    some samples (its first 4 + 4 i), so that what stands in for an absent input is trained too."""
    if not getattr(fusion, "missing_inputs", False):
        return fusion(*inputs)
    rows = inputs[0].shape[0]
    present = torch.ones(rows, len(inputs), dtype=torch.bool)
    for index in range(len(inputs)):
        present[4 * index : 4 * index + 4, index] = False
    return fusion(*inputs, present=present)


def check_determinism(factory: Factory) -> None:
    """Same seed, same ``state_dict``; ``reset_parameters`` re-draws; eval mode is deterministic."""
    with torch.random.fork_rng():
        torch.manual_seed(3)
        first = factory()
        torch.manual_seed(3)
        second = factory()
        for key, value in first.state_dict().items():
            assert torch.equal(value, second.state_dict()[key]), f"{key} differs under the same seed"
        assert callable(getattr(first, "reset_parameters", None)), (
            f"{type(first).__name__} has no reset_parameters(): the fusion must provide one that "
            "re-initialises every parameter and buffer (fusionlib.Fusion gives one that resets every submodule)"
        )
        before = copy.deepcopy(first.state_dict())
        torch.manual_seed(4)
        first.reset_parameters()
        changed = [
            k
            for k, v in first.state_dict().items()
            if v.is_floating_point() and not torch.equal(v, before[k])
        ]
        assert changed, "reset_parameters() changed no parameter"
        torch.manual_seed(4)
        second.reset_parameters()
        for key, value in first.state_dict().items():
            assert torch.equal(value, second.state_dict()[key]), f"{key} differs after a seeded reset"
    fusion = _eval(first)
    inputs = make_inputs(fusion, (4,))
    with torch.no_grad():
        assert torch.equal(fusion(*inputs), fusion(*inputs)), "eval mode is not deterministic (dropout on?)"


def check_autocast(factory: Factory) -> None:
    """Under ``torch.autocast("cpu", dtype=torch.bfloat16)`` the forward is finite and close to float32's,
    and a training step's backward runs, giving every trainable parameter a finite gradient of its own
    dtype (autocast trains float32 weights)."""
    fusion = _eval(factory())
    inputs = make_inputs(fusion, (3,))
    with torch.no_grad():
        expected = fusion(*inputs)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = fusion(*inputs)
    assert out.shape == expected.shape, f"autocast output shape {tuple(out.shape)}"
    assert torch.isfinite(out).all(), "autocast output is not finite"
    _close(fusion, out, expected, "autocast output against float32", computed_in=torch.bfloat16)
    fusion.train()
    inputs = make_inputs(fusion, (16,), requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = _training_call(fusion, inputs).float().square().mean()
    loss.backward()
    for name, parameter in fusion.named_parameters():
        if not parameter.requires_grad:
            continue
        grad = parameter.grad
        assert grad is not None, f"parameter {name} received no gradient in an autocast training step"
        assert grad.dtype == parameter.dtype, (
            f"parameter {name} ({parameter.dtype}) got a {grad.dtype} gradient"
        )
        assert torch.isfinite(grad).all(), f"parameter {name} has a non-finite gradient under autocast"


def _calling(fusion: Any) -> Callable[..., Any]:
    """A new function (with a code object of its own) that calls ``fusion``.

    Compiling it rather than the module keeps this check's compiled code off ``Fusion.forward``, whose
    cache the user's compiled fusions share (and whose recompile limit they would use up), and lets the
    check's compiled code be freed with the function.
    """

    def call(*inputs: Tensor) -> Any:
        return fusion(*inputs)

    return types.FunctionType(call.__code__.replace(), call.__globals__, "call", None, call.__closure__)


def check_compile(factory: Factory) -> None:
    """``torch.compile(fullgraph=True)`` (aot_eager) matches eager; compiled input errors stay ValueError.

    The process's other compiled code is left as it is (no ``torch._dynamo.reset()``): the check compiles
    a function of its own, and reaching the recompile limit fails it instead of running eagerly.
    """
    import torch._dynamo

    fusion = _eval(factory())
    with torch._dynamo.config.patch(fail_on_recompile_limit_hit=True):
        compiled = torch.compile(_calling(fusion), backend="aot_eager", fullgraph=True)
        with torch.no_grad():
            for leading in [(3,), (2, 5)]:
                inputs = make_inputs(fusion, leading)
                _close(
                    fusion, compiled(*inputs), fusion(*inputs), f"compiled output for leading dims {leading}"
                )
        lenient = torch.compile(_calling(fusion), backend="aot_eager")
        wrong = make_inputs(fusion, (2,))
        wrong[0] = torch.randn(2, fusion.input_dims[0] + 1)
        _expect_value_error(lenient, wrong, "input 0 must have last dimension")


def check_parameter_count(factory: Factory) -> None:
    """The class's closed-form ``num_parameters`` equals the count of the built module."""
    fusion = factory()
    if not isinstance(fusion, Fusion):
        return
    hyperparameters = fusion.hyperparameters()
    try:
        expected = type(fusion).num_parameters(fusion.input_dims, fusion.output_dim, **hyperparameters)
    except NotImplementedError:
        return
    counted = count_parameters(fusion)
    assert counted == expected, f"num_parameters() says {expected}, the module has {counted}"


def check_flops(factory: Factory) -> None:
    """The class's closed-form ``flops`` against ``torch.utils.flop_counter`` on an eval forward, at
    batch 1 and 5: the matrix products and convolutions flop_counter counts (2 per multiply-accumulate,
    fusionlib's convention) must agree exactly, integers being counted, and what flop_counter does not
    count (MCB's FFTs) is the fusion's `closed_form_uncounted_flops`. A count that is right at one batch
    and wrong at another (not linear in the rows) fails too."""
    from torch.utils.flop_counter import FlopCounterMode

    fusion = _eval(factory())
    if not isinstance(fusion, Fusion) or fusion.missing_inputs:
        return  # with absent inputs the FLOPs are the same fusion's (a placeholder is a select)
    cls = type(fusion)
    hyperparameters = fusion.hyperparameters()
    for batch in (1, 5):
        try:
            closed = cls.flops(fusion.input_dims, fusion.output_dim, batch, **hyperparameters)
        except NotImplementedError:
            return
        uncounted = cls.uncounted_flops(fusion.input_dims, fusion.output_dim, batch, **hyperparameters)
        with FlopCounterMode(display=False) as counter, torch.no_grad():
            fusion(*make_inputs(fusion, (batch,)))
        counted = counter.get_total_flops()
        assert closed - uncounted == counted, (
            f"flops() at batch {batch} says {closed} ({uncounted} of them uncounted by flop_counter), "
            f"torch.utils.flop_counter counts {counted} in a forward"
        )


def check_absent_inputs(factory: Factory) -> None:
    """Built with ``missing_inputs=True``: a sample's output does not depend on its absent inputs (NaN
    there gives the same, finite output, and zero gradient there), and ``None`` is an input absent from
    every sample. Built without it: a ``None`` input is refused with a ValueError naming the option."""
    fusion = _eval(factory())
    if not isinstance(fusion, Fusion):
        return
    count = len(fusion.input_dims)
    inputs = make_inputs(fusion, (6,))
    if not fusion.missing_inputs:
        try:
            fusion(None, *inputs[1:])
        except ValueError as error:
            assert "missing_inputs=True" in str(error), f"a None input's error {str(error)!r} should say how to enable absent inputs (missing_inputs=True)"  # fmt: skip
            return
        raise AssertionError("a None input was accepted by a fusion built without missing_inputs=True")
    generator = torch.Generator().manual_seed(0)
    present = torch.rand(6, count, generator=generator) > 0.5
    present[0], present[1] = True, False  # every input present, and none
    expected = fusion(*inputs, present=present)
    poisoned = [
        torch.where(present[:, index : index + 1], x, float("nan")).requires_grad_(True)
        for index, x in enumerate(inputs)
    ]
    out = fusion(*poisoned, present=present)
    assert torch.isfinite(out).all(), "NaN in absent inputs reached the output"
    assert torch.equal(out.detach(), expected.detach()), (
        "a sample's output changed with its absent inputs' values"
    )
    out.sum().backward()
    for index, x in enumerate(poisoned):
        grad = x.grad
        assert grad is not None and torch.isfinite(grad).all(), f"input {index}'s gradient is not finite"
        assert torch.all(grad[~present[:, index]] == 0), f"absent values of input {index} got a gradient"
    # Masking after a projection lets NaN into the projection's weight gradient (0 * NaN): the weights'
    # gradients must be finite too, and the same as without the NaN.
    clean = [x.detach().clone().requires_grad_(True) for x in inputs]
    fusion.zero_grad()
    fusion(*clean, present=present).sum().backward()
    expected_grads = {n: p.grad.clone() for n, p in fusion.named_parameters() if p.grad is not None}
    fusion.zero_grad()
    fusion(*poisoned, present=present).sum().backward()
    for name, parameter in fusion.named_parameters():
        if parameter.grad is None:
            continue
        assert torch.isfinite(parameter.grad).all(), f"NaN in absent inputs reached the gradient of {name}"
        _same(parameter.grad, expected_grads[name], f"the gradient of {name} with NaN in absent inputs")
    absent_second = torch.ones(count, dtype=torch.bool)
    absent_second[1] = False
    # None stands in as one unbatched placeholder, which takes other kernels than a batch of them.
    _close(
        fusion, fusion(inputs[0], None, *inputs[2:]), fusion(*inputs, present=absent_second), "a None input"
    )


CHECKS: dict[str, Callable[[Factory], None]] = {
    "attributes": check_attributes,
    "dtypes": check_dtypes,  # before 'shapes', which computes in float64
    "shapes": check_shapes_and_broadcasting,
    "input_errors": check_input_errors,
    "named_inputs": check_named_inputs,
    "empty_batch": check_empty_batch,
    "input_dtypes": check_input_dtypes,
    "meta": check_meta_device,
    "repr": check_repr,
    "serialization": check_serialization,
    "gradients": check_gradients,
    "determinism": check_determinism,
    "autocast": check_autocast,
    "parameter_count": check_parameter_count,
    "flops": check_flops,
    "absent_inputs": check_absent_inputs,
    "compile": check_compile,
}


def assert_fusion_contract(factory: Factory, *, skip: Sequence[str] = ()) -> None:
    """Run every generic check on the fusion that ``factory(**factory_kwargs)`` builds.

    Args:
        factory: a callable returning a new fusion, such as ``functools.partial(MyFusion, (16, 8), 4)``.
            Where it accepts ``device=`` and ``dtype=`` keywords they are passed; a factory without them
            (``lambda: MyFusion((16, 8), 4)``) is called under ``torch.device("meta")`` and its fusion
            converted with ``.to(dtype)`` instead.
        skip: names of checks to leave out (keys of `CHECKS`), for a fusion that cannot support one.

    Raises:
        AssertionError: naming the first check that failed and why, also where the fusion raised
            another exception (the message says what the fusion or the factory must provide).

    Examples:
        >>> import functools, fusionlib as fl
        >>> from fusionlib.testing import assert_fusion_contract
        >>> assert_fusion_contract(functools.partial(fl.MLB, (6, 5), 3, mm_dim=8), skip=("compile",))
    """
    __tracebackhide__ = True
    unknown = sorted(set(skip) - set(CHECKS))
    if unknown:
        raise ValueError(f"assert_fusion_contract: unknown checks {unknown}; choose from {sorted(CHECKS)}")
    with torch.random.fork_rng():
        torch.manual_seed(0)
        for name, check in CHECKS.items():
            if name in skip:
                continue
            try:
                check(factory)
            except AssertionError as error:
                raise AssertionError(f"fusion contract check {name!r} failed: {error}") from error
            except Exception as error:
                raise AssertionError(
                    f"fusion contract check {name!r} failed: it raised {type(error).__name__}: {error}"
                ) from error
