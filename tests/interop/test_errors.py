"""Every way a migration can go wrong is an InteropError that names the key or the option."""

from __future__ import annotations

import re
from typing import Any

import pytest
import torch

import fusionlib as fl
from fusionlib import interop
from fusionlib.interop import InteropError

from .reference_fusions import reference_state

SIZES = {"input_dims": [7, 5], "output_dim": 3}
BLOCK = {"type": "block", **SIZES, "mm_dim": 12, "chunks": 3, "rank": 2}
SHARED_MUTAN = {
    "type": "mutan",
    "input_dims": [6, 6],
    "output_dim": 3,
    "mm_dim": 8,
    "rank": 2,
    "shared": True,
}


@pytest.mark.parametrize(
    ("source", "options", "message"),
    [
        ("block", {**BLOCK, "type": "blok"}, "options['type']='blok' is not a block.bootstrap.pytorch fusion; choose one of 'block'"),
        ("configilm", {**BLOCK, "type": "mcb"}, "ConfigILM has no MCB"),
        ("block", {**BLOCK, "normalize": False}, "block.bootstrap.pytorch Block has no option 'normalize'"),
        ("block", {**SIZES, "type": "mfh", "dropout_pre_norm": 0.1}, "ConfigILM 'dropout_pre_norm': use 'dropout_pre_lin'"),
        ("configilm", {**SIZES, "type": "mfh", "dropout_pre_lin": 0.1}, "ConfigILM MFH has no option 'dropout_pre_lin'"),
        ("block", {**BLOCK, "input_dims": [7, 5, 3]}, "options['input_dims'] must list the 2 input sizes"),
        ("block", {k: v for k, v in BLOCK.items() if k != "output_dim"}, "options has no 'output_dim'"),
        ("block", {**BLOCK, "mm_dim": 0}, "Block option 'mm_dim' must be a positive int, got 0"),
        ("block", {**BLOCK, "shared": 1}, "Block option 'shared' must be a bool, got 1"),
        ("block", {**BLOCK, "dropout_input": 1.0}, "Block option 'dropout_input' must be in [0, 1) for fusionlib, got 1.0"),
        ("block", {**BLOCK, "pos_norm": "middle"}, "Block option 'pos_norm' must be 'before_cat' or 'after_cat', got 'middle'"),
        ("block", {**BLOCK, "mm_dim": 4, "chunks": 7}, "splits into [1, 1, 1, 1, 0, 0, 0], which the reference cannot build"),
        ("block", {**SIZES, "type": "block_tucker", "mm_dim": 20, "chunks": 6}, "BlockTucker with mm_dim=20 and chunks=6 splits into [4, 4, 4, 4, 4, 0]"),
        ("block", {**SIZES, "type": "mlb", "activ_input": "swish"}, "MLB option 'activ_input'='swish' is not an elementwise activation of torch.nn.functional"),
        ("block", {**SIZES, "type": "cat_mlp", "dimensions": None}, "ConcatMLP option 'dimensions' must be a list of ints, got None"),
        ("block", {**SIZES, "type": "cat_mlp", "activation": None}, "ConcatMLP option 'activation'=None: the reference applies it between its layers"),
        ("mxnet", BLOCK, "source must be one of 'block', 'mmf', 'configilm', got 'mxnet'"),
    ],
)  # fmt: skip
def test_options_errors(source: str, options: dict[str, Any], message: str) -> None:
    with pytest.raises(InteropError, match=re.escape(message)):
        interop.fusion_config(options, source=source)
    with pytest.raises(ValueError, match=re.escape(message)):  # InteropError is a ValueError
        interop.from_reference(options, source=source)


def test_options_must_be_a_dict() -> None:
    with pytest.raises(InteropError, match="options must be a dict, got list"):
        interop.fusion_config([("type", "block")])  # type: ignore[arg-type]


def _problem(
    options: dict[str, Any], state: dict[str, torch.Tensor], *, source: str = "block", prefix: str = ""
) -> str:
    with pytest.raises(InteropError) as caught:
        interop.convert_state_dict(options, state, source=source, prefix=prefix)
    with pytest.raises(InteropError, match=re.escape(str(caught.value))):
        interop.from_reference(options, state, source=source, prefix=prefix)
    return str(caught.value)


def test_missing_unexpected_and_misshapen_keys_are_all_named_at_once() -> None:
    state = reference_state("block", BLOCK)
    del state["linear_out.bias"]
    state["linear2.weight"] = torch.zeros(3, 3, dtype=torch.float64)
    state["merge_linears1.2.weight"] = torch.zeros(8, 3, dtype=torch.float64)
    message = _problem(BLOCK, state)
    assert message.startswith("the state dict does not match block.bootstrap.pytorch Block(input_dims=[7, 5]")
    assert "missing key 'linear_out.bias'" in message
    assert "unexpected key 'linear2.weight'" in message
    assert "'merge_linears1.2.weight' has shape (8, 3); the options give (8, 4)" in message
    assert message.count("\n  - ") == 3


def test_a_wrong_option_shows_as_shapes_named_by_key() -> None:
    state = reference_state("block", {**BLOCK, "mm_dim": 16})
    message = _problem(BLOCK, state)
    assert "'linear0.weight' has shape (16, 7); the options give (12, 7)" in message
    assert "'linear_out.weight' has shape (3, 16); the options give (3, 12)" in message


def test_a_wrong_chunk_count_shows_as_missing_and_unexpected_chunks() -> None:
    state = reference_state("block", {**BLOCK, "chunks": 4})
    message = _problem(BLOCK, state)
    assert "unexpected key 'merge_linears0.3.weight'" in message


def test_keys_are_named_with_their_prefix() -> None:
    state = {f"net.fusion.{k}": v for k, v in reference_state("block", BLOCK).items()}
    del state["net.fusion.linear0.bias"]
    assert "missing key 'net.fusion.linear0.bias'" in _problem(BLOCK, state, prefix="net.fusion.")


def test_no_entry_under_the_prefix_is_every_key_missing() -> None:
    state = reference_state("block", BLOCK)
    message = _problem(BLOCK, state, prefix="fusion.")
    assert "missing key 'fusion.linear0.weight'" in message


def test_dtypes_are_checked() -> None:
    state = reference_state("block", BLOCK)
    state["linear0.weight"] = state["linear0.weight"].long()
    assert "'linear0.weight' must be floating point, got dtype torch.int64" in _problem(BLOCK, state)
    mcb = {**BLOCK, "type": "mcb", "mm_dim": 16}
    del mcb["chunks"], mcb["rank"]
    sketches = reference_state("block", mcb)
    sketches["mcb.sketch1.h"] = sketches["mcb.sketch1.h"].double()
    assert "'mcb.sketch1.h' must hold integer indices, got dtype torch.float64" in _problem(mcb, sketches)
    state = reference_state("block", BLOCK)
    state["linear0.weight"] = [[0.0]]  # type: ignore[assignment]
    assert "'linear0.weight' must be a Tensor, got list" in _problem(BLOCK, state)


def test_shared_copies_must_agree() -> None:
    state = reference_state("block", SHARED_MUTAN)
    state["merge_linear1.weight"] = state["merge_linear1.weight"] + 1
    message = _problem(SHARED_MUTAN, state)
    assert message.startswith("merge_linear1.weight differs from merge_linear0.weight: with shared=True")
    shared_block = {**BLOCK, "input_dims": [6, 6], "shared": True}
    state = reference_state("block", shared_block)
    state["linear1.bias"] = torch.zeros_like(state["linear1.bias"])
    assert _problem(shared_block, state).startswith("linear1.bias differs from linear0.bias")


def test_configilm_mfh_aliases_must_agree() -> None:
    options = {"type": "mfh", "input_dims": [7, 5], "output_dim": 3, "mm_dim": 6, "factor": 2}
    state = reference_state("configilm", options)
    state["linear0.weight"] = state["linear0.weight"].clone()
    state["linear0.weight"][0, 0] += 1
    message = _problem(options, state, source="configilm")
    assert message == (
        "linear0.weight differs from linear0_0.weight: ConfigILM's MFH registers its first stage under both names"
    )
    # The same checkpoint without the aliases is a block.bootstrap one, not a ConfigILM one.
    del state["linear0.weight"], state["linear0.bias"], state["linear1.weight"], state["linear1.bias"]
    assert "missing key 'linear0.weight'" in _problem(options, state, source="configilm")


MCB = {"type": "mcb", "input_dims": [7, 5], "output_dim": 3, "mm_dim": 16}


def test_mcb_sketches_are_validated() -> None:
    state = reference_state("block", MCB)
    state["mcb.sketch2.h"] = state["mcb.sketch2.h"].clone()
    state["mcb.sketch2.h"][0] = 16
    assert _problem(MCB, state) == "mcb.sketch2.h must hold indices in [0, mm_dim=16), got values in [" + (
        f"{int(state['mcb.sketch2.h'].min())}, 16]"
    )
    state = reference_state("block", MCB)
    state["mcb.sketch1.s"] = state["mcb.sketch1.s"] * 0.5
    assert _problem(MCB, state) == "mcb.sketch1.s must hold only +1 and -1"
    dense = reference_state("mmf", MCB)
    dense["mcb.sketch1"] = dense["mcb.sketch1"].clone()
    row = dense["mcb.sketch1"][3]
    row[(row == 0).nonzero()[0]] = 1.0
    assert _problem(MCB, dense, source="mmf") == (
        "mcb.sketch1 must have exactly one nonzero per row (a count sketch); row 3 has 2"
    )


@pytest.mark.parametrize(
    ("source", "fusion", "message"),
    [
        ("block", fl.Bilinear((7, 5), 3), "fusionlib's Bilinear has no counterpart in block.bootstrap.pytorch"),
        ("block", fl.BLOCK((7, 5, 4), 3, mm_dim=12, chunks=3, rank=2), "fusions are binary; this Block fuses 3 inputs"),
        ("mmf", fl.BLOCK((7, 5), 3, mm_dim=12, chunks=3, rank=2, normalize=False), "MMF's Block always normalises"),
        ("block", fl.BLOCK((7, 5), 3, mm_dim=4, chunks=3, rank=2), "splits into [2, 1, 1] in fusionlib but [2, 2, 0]"),
        ("block", fl.BlockTucker((7, 5), 3, mm_dim=9, chunks=4), "splits into [3, 2, 2, 2] in fusionlib but [3, 3, 3, 0]"),
        ("block", fl.MFH((7, 5), 3, mm_dim=6, order=3), "MFH has two stages; this one has order=3"),
        ("block", fl.MCB((7, 5), 3, mm_dim=16, normalize=True), "MCB does not normalise; this one has normalize=True"),
        ("configilm", fl.MCB((7, 5), 3, mm_dim=16), "ConfigILM has no MCB"),
        ("block", fl.ConcatMLP((7, 5), 3, dimensions=(4,), activ_hidden=None), "ConcatMLP needs an activation"),
        ("block", torch.nn.Linear(3, 3), "Linear is not one of fusionlib's fusions"),
    ],
)  # fmt: skip
def test_writing_out_what_the_reference_cannot_express(
    source: str, fusion: torch.nn.Module, message: str
) -> None:
    with pytest.raises(InteropError, match=re.escape(message)):
        interop.to_reference(fusion, source=source)


def test_a_custom_subclass_is_not_written_out() -> None:
    class Custom(fl.MLB):
        pass

    with pytest.raises(InteropError, match="Custom is not one of fusionlib's fusions"):
        interop.reference_options(Custom((7, 5), 3, mm_dim=8))


def test_writing_out_a_model_state_dict_needs_the_fusion_under_the_prefix() -> None:
    fusion = fl.MLB((7, 5), 3, mm_dim=8)
    model_state = {f"fusion.{k}": v for k, v in fusion.state_dict().items()}
    with pytest.raises(InteropError, match=re.escape("missing keys ['head.projections.linears.0.weight'")):
        interop.reference_state_dict(fusion, model_state, prefix="head.")


def test_a_fusion_with_missing_inputs_names_the_option_not_the_placeholders():
    fusion = fl.MLB((6, 9), 5, mm_dim=8, missing_inputs=True)
    with pytest.raises(
        InteropError,
        match=r"built with missing_inputs=True; block.bootstrap.pytorch fusions have no absent inputs",
    ):
        interop.to_reference(fusion)


def test_from_reference_takes_numpy_input_dims_as_fl_create_does():
    import numpy as np

    options = interop.reference_options(fl.MLB((6, 9), 5, mm_dim=8))
    for dims in (np.array([6, 9]), (np.int64(6), np.int64(9)), torch.tensor([6, 9])):
        fusion = interop.from_reference({**options, "input_dims": dims})
        assert fusion.input_dims == (6, 9)
        assert type(fusion.input_dims[0]) is int
