"""Deployment: torch.compile (inductor), torch.export with a dynamic batch, ONNX with onnxruntime parity."""

from __future__ import annotations

import warnings

import pytest
import torch

import fusionlib as fl
from fusionlib.testing import make_inputs
from fusionlib.testing.tolerances import fusion_tolerance

from .configs import SMALL
from .conftest import REQUIRED_EXTRAS, import_extra


def build(name):
    return fl.create(name, **SMALL[name]).eval()


def dynamic_batch(fusion):
    # forward(*inputs) takes one variadic argument: its spec is the tuple of the inputs' specs.
    batch = torch.export.Dim("batch", min=1, max=1024)
    return (tuple({0: batch} for _ in fusion.input_dims),)


@pytest.mark.slow
def test_inductor_compiles_block_to_the_eager_values():
    import torch._dynamo

    torch._dynamo.reset()
    fusion = fl.BLOCK((26, 256), 7, mm_dim=256, chunks=5, rank=5).eval()
    compiled = torch.compile(fusion, fullgraph=True)
    with torch.no_grad():
        for batch in (12, 3):
            inputs = make_inputs(fusion, (batch,))
            fusion_tolerance(fusion, torch.float32).assert_close(
                compiled(*inputs), fusion(*inputs), "inductor"
            )
    torch._dynamo.reset()


def test_compiled_fullgraph_input_errors_carry_the_message():
    import torch._dynamo

    torch._dynamo.reset()
    fusion = build("block")
    compiled = torch.compile(fusion, backend="aot_eager", fullgraph=True)
    compiled(*make_inputs(fusion, (2,)))
    # With fullgraph=True Dynamo reports any exception of the traced code as Unsupported, with its text
    # (whole, or as the pieces of its format string, as torch versions differ).
    with pytest.raises(RuntimeError) as raised:
        compiled(torch.randn(2, 6), torch.randn(2, 10))
    for piece in ("BLOCK", "input 1", " must have last dimension ", "9"):
        assert piece in str(raised.value), str(raised.value)
    torch._dynamo.reset()


@pytest.mark.parametrize("name", fl.list_fusions())
def test_torch_export_with_a_dynamic_batch(name):
    fusion = build(name)
    program = torch.export.export(
        fusion, tuple(make_inputs(fusion, (4,))), dynamic_shapes=dynamic_batch(fusion)
    )
    exported = program.module()
    for batch in (1, 7):
        inputs = make_inputs(fusion, (batch,), seed=batch)
        with torch.no_grad():
            torch.testing.assert_close(exported(*inputs), fusion(*inputs))


def test_requested_extras_are_installed():
    # CI sets FUSIONLIB_REQUIRE_EXTRAS=onnx: a missing package must fail here, never skip silently.
    for extra, modules in {"onnx": ("onnx", "onnxscript", "onnxruntime")}.items():
        if extra in REQUIRED_EXTRAS:
            for module in modules:
                import_extra(module, extra)
    if not REQUIRED_EXTRAS:
        pytest.skip("no extras requested (set FUSIONLIB_REQUIRE_EXTRAS)")


@pytest.mark.onnx
@pytest.mark.parametrize("name", fl.list_fusions())
def test_onnx_export_matches_onnxruntime(name, tmp_path):
    onnxruntime = import_extra("onnxruntime", "onnx")
    import_extra("onnxscript", "onnx")
    fusion = build(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            fusion, tuple(make_inputs(fusion, (4,))), dynamo=True, dynamic_shapes=dynamic_batch(fusion),
            verbose=False,
        )  # fmt: skip
    path = tmp_path / f"{name}.onnx"
    program.save(str(path))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for batch in (1, 5):
        inputs = make_inputs(fusion, (batch,), seed=batch)
        feeds = {arg.name: x.numpy() for arg, x in zip(session.get_inputs(), inputs)}
        (out,) = session.run(None, feeds)
        with torch.no_grad():
            # onnxruntime's FFT and GEMM kernels: another rounding of the same formula.
            expected = fusion(*inputs)
            fusion_tolerance(fusion, torch.float32).assert_close(
                torch.from_numpy(out), expected, "onnxruntime"
            )
