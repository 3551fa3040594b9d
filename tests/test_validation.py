"""Every hyperparameter is validated at construction, and every input at call time, with clear messages."""

from __future__ import annotations

import re

import pytest
import torch
from torch import nn

import fusionlib as fl

WRONG = [
    (
        fl.BLOCK,
        {"chunks": 30, "mm_dim": 20},
        ValueError,
        r"BLOCK: chunks must be at most mm_dim=20 .*got chunks=30",
    ),
    (fl.BLOCK, {"rank": 0}, ValueError, r"BLOCK: rank must be >= 1, got 0"),
    (fl.BLOCK, {"mm_dim": 2.5}, TypeError, r"BLOCK: mm_dim must be an int, got 2.5 \(type float\)"),
    (fl.BLOCK, {"mm_dim": True}, TypeError, r"BLOCK: mm_dim must be an int, got True \(type bool\)"),
    (
        fl.BLOCK,
        {"pos_norm": "middle"},
        ValueError,
        r"pos_norm must be one of 'before_cat', 'after_cat', got 'middle'",
    ),
    (fl.BLOCK, {"shared": True}, ValueError, r"shared=True .* input_dims must be equal, got \[3, 4\]"),
    (fl.BLOCK, {"shared": 1}, TypeError, r"BLOCK: shared must be a bool, got 1"),
    (fl.BLOCK, {"dropout_input": 1.0}, ValueError, r"BLOCK: dropout_input must be in \[0, 1\), got 1.0"),
    (
        fl.BLOCK,
        {"dropout_output": "0.1"},
        TypeError,
        r"dropout_output must be a float in \[0, 1\), got '0.1'",
    ),
    (fl.BlockTucker, {"chunks": 0}, ValueError, r"BlockTucker: chunks must be >= 1, got 0"),
    (fl.MUTAN, {"normalize": "yes"}, TypeError, r"MUTAN: normalize must be a bool"),
    (fl.Tucker, {"shared": True}, ValueError, r"Tucker: shared=True"),
    (
        fl.MLB,
        {"activ_input": "swish"},
        ValueError,
        r"MLB: activ_input must be one of None, 'celu', .*'relu', .*got 'swish'",
    ),
    (fl.MFB, {"factor": 0}, ValueError, r"MFB: factor must be >= 1, got 0"),
    (fl.MFH, {"order": 0}, ValueError, r"MFH: order must be >= 1, got 0"),
    (fl.MCB, {"mm_dim": 0}, ValueError, r"MCB: mm_dim must be >= 1, got 0"),
    (
        fl.ConcatMLP,
        {"dimensions": 500},
        TypeError,
        r"ConcatMLP: dimensions must be a sequence of ints, got 500",
    ),
    (fl.ConcatMLP, {"dimensions": (500, 0)}, ValueError, r"ConcatMLP: dimensions\[1\] must be >= 1, got 0"),
    (
        fl.ConcatMLP,
        {"activ_hidden": "swish"},
        ValueError,
        r"ConcatMLP: activ_hidden must be one of None, .celu., .*got .swish.",
    ),
    (fl.Bilinear, {"bias": None}, TypeError, r"Bilinear: bias must be a bool"),
]


@pytest.mark.parametrize(("cls", "options", "error", "message"), WRONG)
def test_bad_hyperparameters_raise_at_construction(cls, options, error, message):
    with pytest.raises(error, match=message):
        cls((3, 4), 2, **options)


@pytest.mark.parametrize(
    ("input_dims", "output_dim", "error", "message"),
    [
        ((3,), 2, ValueError, r"input_dims must have at least 2 entries, got 1 \(\[3\]\)"),
        ("34", 2, TypeError, r"input_dims must be a sequence of ints, got '34'"),
        ((3, 0), 2, ValueError, r"input_dims\[1\] must be >= 1, got 0"),
        ((3, 4), 0, ValueError, r"output_dim must be >= 1, got 0"),
        ((3, 4), 2.0, TypeError, r"output_dim must be an int, got 2.0"),
    ],
)
def test_bad_sizes_raise_at_construction(input_dims, output_dim, error, message):
    with pytest.raises(error, match=message):
        fl.MLB(input_dims, output_dim)


def test_hyperparameters_are_keyword_only():
    with pytest.raises(TypeError):
        fl.BLOCK((3, 4), 2, 16)


@pytest.mark.parametrize(
    ("inputs", "message"),
    [
        ([torch.randn(2, 3)], r"BLOCK: expected 2 inputs \(input_dims=\[3, 4\]\), got 1"),
        ([torch.randn(2, 3)] * 3, r"BLOCK: expected 2 inputs \(input_dims=\[3, 4\]\), got 3"),
        (
            [torch.randn(8, 20, 3), torch.randn(8, 20, 5)],
            r"input 1 must have last dimension 4 \(input_dims\[1\]\), got shape \(8, 20, 5\)",
        ),
        (
            [torch.randn(4), torch.randn(4)],
            r"input 0 must have last dimension 3 \(input_dims\[0\]\), got shape \(4,\)",
        ),
        ([torch.tensor(1.0), torch.randn(4)], r"input 0 must have last dimension 3 .*got shape \(\)"),
        (
            [torch.randn(2, 3), torch.randn(3, 4)],
            r"leading dims of the inputs must broadcast, got shapes \[\(2, 3\), \(3, 4\)\]",
        ),
    ],
)
def test_bad_inputs_raise_value_errors_naming_the_input(inputs, message):
    fusion = fl.BLOCK((3, 4), 2, mm_dim=8, chunks=2, rank=2)
    with pytest.raises(ValueError, match=message):
        fusion(*inputs)


def test_non_tensor_inputs_are_type_errors():
    with pytest.raises(TypeError, match="MLB: input 1 must be a Tensor, got list"):
        fl.MLB((3, 4), 2, mm_dim=4)(torch.randn(3), [0.0] * 4)


TWO_INPUT_CALLS = [
    (torch.randn(2, 3), torch.randn(2, 4)),
    (torch.randn(3), torch.randn(4)),
    (torch.randn(5, 1, 3), torch.randn(2, 4)),
    (torch.randn(2, 3), torch.randn(3, 4)),
    (torch.randn(2, 4), torch.randn(2, 4)),
    (torch.randn(2, 3), torch.randn(2, 3)),
    (torch.tensor(1.0), torch.randn(4)),
    (torch.randn(2, 3), torch.tensor(1.0)),
    (torch.randn(0, 3), torch.randn(0, 4)),
    (torch.randn(2, 3), None),
    (torch.randn(2, 3), [0.0] * 4),
    (nn.Parameter(torch.randn(2, 3)), torch.randn(2, 4)),
]


@pytest.mark.parametrize(("x", "y"), TWO_INPUT_CALLS)
def test_the_two_input_fast_path_agrees_with_the_full_check(x, y):
    # check_inputs checks a call of two tensors with the same leading dims in one expression; what it
    # accepts and refuses, and with which message, must be exactly what the input-by-input check does.
    fusion = fl.MLB((3, 4), 2, mm_dim=4)
    expected = _refusal(lambda: fusion.check_each((x, y)))
    if expected is None:
        fusion.check_inputs((x, y))
        torch.testing.assert_close(fusion(x, y), fusion.fusion_forward(x, y), rtol=0, atol=0)
    else:
        for call in (lambda: fusion.check_inputs((x, y)), lambda: fusion(x, y)):
            with pytest.raises(type(expected), match=re.escape(str(expected))):
                call()


def _refusal(call):
    """The TypeError or ValueError ``call()`` raises, else None."""
    try:
        call()
    except (TypeError, ValueError) as error:
        return error
    return None


def test_a_fusion_that_checks_more_keeps_its_checks_on_the_fast_path():
    class Picky(fl.MLB):
        def check_inputs(self, inputs):
            super().check_inputs(inputs)
            if inputs[0].shape[0] > 1:
                raise ValueError("Picky: one row at a time")

    fusion = Picky((3, 4), 2, mm_dim=4)
    assert fusion(torch.randn(1, 3), torch.randn(1, 4)).shape == (1, 2)
    with pytest.raises(ValueError, match="one row at a time"):
        fusion(torch.randn(2, 3), torch.randn(2, 4))
    # MCB adds a dtype check to shapes that the fast path accepts.
    mcb = fl.create("mcb", **fl.get_fusion_class("mcb").small_config)
    x, y = (torch.randn(2, dim, dtype=torch.float64) for dim in mcb.input_dims)
    with pytest.raises(TypeError, match=r"MCB: input 0 has dtype torch\.float64"):
        mcb(x, y)
