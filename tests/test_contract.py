"""The generic contract, parametrized over every registered fusion (and n-ary / shared variants)."""

from __future__ import annotations

import functools

import pytest
import torch

import fusionlib as fl
from fusionlib.testing import assert_fusion_contract

from .configs import BINARY, SHAREABLE, SMALL, shared, three_inputs


def test_every_registered_fusion_has_a_small_config():
    assert sorted(SMALL) == fl.list_fusions()


@pytest.mark.parametrize("name", fl.list_fusions())
def test_contract(name):
    assert_fusion_contract(functools.partial(fl.create, name, **SMALL[name]))


@pytest.mark.parametrize("name", fl.list_fusions())
def test_contract_with_missing_inputs(name):
    # Every check again with placeholders in the module: counts, dtypes, meta, config, pickling.
    assert_fusion_contract(
        functools.partial(fl.create, name, **SMALL[name], missing_inputs=True, modality_dropout=0.2),
        skip=("compile",),
    )


@pytest.mark.parametrize("name", fl.list_fusions())
def test_contract_with_missing_inputs_and_no_dropout(name):
    # Without modality dropout no input is absent unless the batch says so: the contract's gradient
    # check must then mark some absent itself, or a learned placeholder looks untrained.
    assert_fusion_contract(
        functools.partial(fl.create, name, **SMALL[name], missing_inputs=True), skip=("compile",)
    )


@pytest.mark.parametrize("name", fl.list_fusions())
def test_contract_with_named_inputs(name):
    # Every check with the inputs declared by name: errors name them, configs carry them, calls by name.
    named = dict(zip(("video", "trajectory"), SMALL[name]["input_dims"]))
    config = {**SMALL[name], "input_dims": named}
    assert_fusion_contract(
        functools.partial(fl.create, name, **config, missing_inputs=True), skip=("compile",)
    )


@pytest.mark.parametrize("name", sorted(set(fl.list_fusions()) - BINARY))
def test_contract_three_inputs(name):
    assert_fusion_contract(functools.partial(fl.create, name, **three_inputs(name)), skip=("compile",))


@pytest.mark.parametrize("name", sorted(SHAREABLE))
def test_contract_shared(name):
    assert_fusion_contract(functools.partial(fl.create, name, **shared(name)), skip=("compile",))


@pytest.mark.parametrize("name", sorted(BINARY))
def test_binary_fusions_reject_a_third_input_at_construction(name):
    with pytest.raises(ValueError, match=r"fuses exactly 2 inputs, got input_dims=\[6, 9, 4\]"):
        fl.create(name, **three_inputs(name))


def test_contract_reports_the_failing_check():
    class Unused(fl.Fusion, free_form=True):
        """An MLB with one parameter the forward never uses: a silently untrained weight."""

        def __init__(self, input_dims=(3, 4), output_dim=2, *, device=None, dtype=None):
            super().__init__(input_dims, output_dim)
            self.inner = fl.MLB(input_dims, output_dim, mm_dim=4, device=device, dtype=dtype)
            self.unused = torch.nn.Parameter(torch.zeros(3, device=device, dtype=dtype))

        def fusion_forward(self, *inputs):
            return self.inner(*inputs)

    with pytest.raises(AssertionError, match="'gradients' failed: parameter unused received no gradient"):
        assert_fusion_contract(Unused, skip=("serialization", "parameter_count", "determinism"))


def test_contract_rejects_unknown_check_names():
    with pytest.raises(ValueError, match=r"unknown checks \['speed'\]"):
        assert_fusion_contract(functools.partial(fl.MLB, (3, 4), 2), skip=("speed",))
