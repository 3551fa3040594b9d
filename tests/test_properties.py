"""Hypothesis properties over random valid configurations and broadcastable leading shapes."""

from __future__ import annotations

import sys

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

import fusionlib as fl
from fusionlib import functional as F
from fusionlib.testing import broadcastable_shapes, fusion_configs, fusion_inputs, make_inputs
from fusionlib.testing.tolerances import fusion_tolerance


@given(st.data(), fusion_configs())
def test_output_shape_is_the_broadcast_of_the_leading_dims(data, config):
    fusion = fl.create(**config).eval()
    inputs = data.draw(fusion_inputs(fusion))
    leading = torch.broadcast_shapes(*(x.shape[:-1] for x in inputs))
    with torch.no_grad():
        out = fusion(*inputs)
    assert out.shape == (*leading, config["output_dim"])
    assert torch.isfinite(out).all()


@given(fusion_configs(), st.integers(1, 5))
def test_batch_consistency_in_eval_mode(config, batch):
    fusion = fl.create(**config).eval()
    inputs = make_inputs(fusion, (batch,), dtype=torch.float64)
    fusion = fusion.double()
    with torch.no_grad():
        out = fusion(*inputs)
        for row in range(batch):
            tolerance = fusion_tolerance(fusion, torch.float64)
            tolerance.assert_close(fusion(*(x[row] for x in inputs)), out[row], f"row {row} alone")


@given(fusion_configs())
def test_permuting_the_batch_commutes_with_the_fusion(config):
    fusion = fl.create(**config).eval().double()
    inputs = make_inputs(fusion, (6,), dtype=torch.float64)
    permutation = torch.randperm(6)
    with torch.no_grad():
        permuted = fusion(*(x[permutation] for x in inputs))
        fusion_tolerance(fusion, torch.float64).assert_close(
            permuted, fusion(*inputs)[permutation], "permuted"
        )


@given(fusion_configs())
def test_every_parameter_receives_a_gradient(config):
    fusion = fl.create(**config).train()
    inputs = make_inputs(fusion, (4,), requires_grad=True)
    fusion(*inputs).sum().backward()
    for name, parameter in fusion.named_parameters():
        assert parameter.grad is not None, f"{name} is never used by the forward"
        assert torch.isfinite(parameter.grad).all(), name


@given(fusion_configs())
def test_dropout_is_inactive_in_eval_mode(config):
    fusion = fl.create(**config).eval()
    inputs = make_inputs(fusion, (3,))
    with torch.no_grad():
        assert torch.equal(fusion(*inputs), fusion(*inputs))


@given(fusion_configs(), st.integers(0, 2**16))
def test_the_same_seed_gives_the_same_state_dict(config, seed):
    torch.manual_seed(seed)
    first = fl.create(**config).state_dict()
    torch.manual_seed(seed)
    second = fl.create(**config).state_dict()
    assert first.keys() == second.keys()
    assert all(torch.equal(first[k], second[k]) for k in first)


# Some torch builds set the CPU to flush subnormals to zero; hypothesis then cannot draw them.
SUBNORMALS = sys.float_info.min / 2 > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@given(st.floats(-1e-30, 1e-30, allow_subnormal=SUBNORMALS) | st.just(0.0) | st.floats(-1e3, 1e3))
def test_signed_sqrt_gradient_is_finite(dtype, z):
    x = torch.tensor([z], dtype=dtype, requires_grad=True)
    F.signed_sqrt(x).sum().backward()
    assert torch.isfinite(x.grad).all()


@given(broadcastable_shapes(1, max_dims=3), st.integers(1, 6))
def test_normalisations_act_on_the_last_dimension_only(shapes, dim):
    z = torch.randn(*shapes[0], dim, dtype=torch.float64)
    out = F.power_normalize(z)
    flat, flat_out = z.reshape(-1, dim), out.reshape(-1, dim)
    for row in range(flat.shape[0]):
        torch.testing.assert_close(flat_out[row], F.power_normalize(flat[row]))


@given(
    st.data(), fusion_configs(names=["block", "mutan", "mlb", "mfb", "mfh", "mcb", "linear_sum", "cat_mlp"])
)
def test_broadcasting_equals_explicit_expansion(data, config):
    fusion = fl.create(**config).eval().double()
    inputs = data.draw(fusion_inputs(fusion, dtype=torch.float64))
    leading = torch.broadcast_shapes(*(x.shape[:-1] for x in inputs))
    expanded = [x.expand(*leading, x.shape[-1]) for x in inputs]
    with torch.no_grad():
        fusion_tolerance(fusion, torch.float64).assert_close(fusion(*inputs), fusion(*expanded), "broadcast")
