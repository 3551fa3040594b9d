"""fusionlib.interop against the reference fusions re-implemented in ``reference_fusions``.

Every case loads a random reference state dict, checks that the fusionlib fusion computes what the
reference would (float64, eval and seeded train mode), writes it back in the reference layout, and
compares the result key by key with what went in.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch

import fusionlib as fl
from fusionlib import interop
from fusionlib.interop.dialects import DIALECTS
from fusionlib.interop.options import reference_chunk_sizes

from .reference_fusions import BLOCK_DEFAULTS, canonical_kind, defaults, reference_forward, reference_state

SIZES = {"input_dims": [7, 5], "output_dim": 3}
SQUARE = {"input_dims": [6, 6], "output_dim": 3}
DROPOUTS = {"dropout_input": 0.2, "dropout_pre_lin": 0.3, "dropout_output": 0.1}

# (source, options): every fusion type, each option that changes the math, and each dialect's quirks.
CASES: list[tuple[str, dict[str, Any]]] = [
    ("block", {"type": "block", **SIZES, "mm_dim": 20, "chunks": 5, "rank": 3}),
    ("block", {"type": "block", **SIZES, "mm_dim": 20, "chunks": 3, "rank": 2, "pos_norm": "after_cat"}),
    ("block", {"type": "block", **SQUARE, "mm_dim": 12, "chunks": 4, "rank": 2, "shared": True}),
    ("block", {"type": "block", **SIZES, "mm_dim": 20, "chunks": 6, "rank": 2}),  # an empty last chunk
    ("block", {"type": "block", **SIZES, "mm_dim": 10, "chunks": 7, "rank": 2, **DROPOUTS}),
    ("block", {"type": "block_tucker", **SIZES, "mm_dim": 12, "chunks": 3}),
    ("block", {"type": "block_tucker", **SIZES, "mm_dim": 10, "chunks": 3, "pos_norm": "after_cat"}),
    ("block", {"type": "block_tucker", **SQUARE, "mm_dim": 8, "chunks": 2, "shared": True, **DROPOUTS}),
    ("block", {"type": "mutan", **SIZES, "mm_dim": 8, "rank": 3}),
    ("block", {"type": "mutan", **SQUARE, "mm_dim": 8, "rank": 2, "shared": True, "normalize": True}),
    ("block", {"type": "mutan", **SIZES, "mm_dim": 8, "rank": 2, **DROPOUTS}),
    ("block", {"type": "tucker", **SIZES, "mm_dim": 6}),
    ("block", {"type": "tucker", **SQUARE, "mm_dim": 6, "shared": True, "normalize": True}),  # never shared
    ("configilm", {"type": "tucker", **SQUARE, "mm_dim": 6, "shared": True}),  # really shared
    ("block", {"type": "mlb", **SIZES, "mm_dim": 10}),  # ReLU on the output, the reference default
    ("block", {"type": "mlb", **SIZES, "mm_dim": 10, "activ_input": "tanh", "activ_output": None,
               "normalize": True, **DROPOUTS}),
    ("block", {"type": "linear_sum", **SIZES, "mm_dim": 10}),
    ("block", {"type": "linear_sum", **SIZES, "mm_dim": 10, "normalize": True, "activ_output": ""}),
    ("block", {"type": "mfb", **SIZES, "mm_dim": 6, "factor": 3}),
    ("block", {"type": "mfb", **SIZES, "mm_dim": 6, "factor": 2, "normalize": True, "activ_output": None,
               "dropout_input": 0.2, "dropout_pre_norm": 0.3, "dropout_output": 0.1}),
    ("block", {"type": "mfh", **SIZES, "mm_dim": 6, "factor": 2}),
    ("block", {"type": "mfh", **SIZES, "mm_dim": 6, "factor": 3, "normalize": True, **DROPOUTS}),
    ("mmf", {"type": "mfh", **SIZES, "mm_dim": 6, "factor": 2, "dropout_pre_lin": 0.3}),
    ("configilm", {"type": "mfh", **SIZES, "mm_dim": 6, "factor": 2, "normalize": True,
                   "dropout_input": 0.2, "dropout_pre_norm": 0.3}),
    ("block", {"type": "mcb", **SIZES, "mm_dim": 16}),
    ("block", {"type": "mcb", **SIZES, "mm_dim": 16, "activ_output": None, "dropout_output": 0.2}),
    ("mmf", {"type": "mcb", **SIZES, "mm_dim": 16}),
    ("block", {"type": "cat_mlp", **SIZES, "dimensions": [9, 4], "activation": "tanh", "dropout": 0.3}),
    ("block", {"type": "cat_mlp", **SIZES, "dimensions": []}),
    ("block", {"type": "cat_mlp", **SIZES}),
    ("mmf", {"type": "concat_mlp", **SIZES, "dimensions": None}),
    ("configilm", {"type": "ConcatMLP", **SIZES, "dimensions": [8]}),
    ("mmf", {"type": "block", **SQUARE, "mm_dim": 12, "chunks": 4, "rank": 2, "shared": True}),
    ("configilm", {"type": "Block", **SIZES, "mm_dim": 12, "chunks": 5, "rank": 2}),
    ("configilm", {"type": "BlockTucker", **SIZES, "mm_dim": 9, "chunks": 3}),
    ("mmf", {"type": "mutan", **SIZES, "mm_dim": 8, "rank": 2, "normalize": True}),
    ("configilm", {"type": "MLB", **SIZES, "mm_dim": 10}),
    ("mmf", {"type": "mfb", **SIZES, "mm_dim": 6, "factor": 2}),
]  # fmt: skip
IDS = [f"{source}-{options['type']}-{index}" for index, (source, options) in enumerate(CASES)]


def _inputs(options: dict[str, Any], batch: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    d0, d1 = options["input_dims"]
    return torch.randn(batch, d0, dtype=torch.float64), torch.randn(batch, d1, dtype=torch.float64)


@pytest.mark.parametrize(("source", "options"), CASES, ids=IDS)
def test_loaded_fusion_computes_the_reference_outputs(source: str, options: dict[str, Any]) -> None:
    state = reference_state(source, options)
    fusion = interop.from_reference(options, state, source=source, dtype=torch.float64).eval()
    x0, x1 = _inputs(options)
    expected = reference_forward(source, options, state, x0, x1)
    torch.testing.assert_close(fusion(x0, x1), expected, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize(("source", "options"), CASES, ids=IDS)
def test_dropouts_sit_where_the_reference_puts_them(source: str, options: dict[str, Any]) -> None:
    # Same seed, same draws in the same order: equal train-mode outputs mean equal dropout positions.
    state = reference_state(source, options)
    fusion = interop.from_reference(options, state, source=source, dtype=torch.float64).train()
    x0, x1 = _inputs(options)
    torch.manual_seed(123)
    expected = reference_forward(source, options, state, x0, x1, train=True)
    torch.manual_seed(123)
    torch.testing.assert_close(fusion(x0, x1), expected, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize(("source", "options"), CASES, ids=IDS)
def test_round_trip_gives_back_the_reference_state_dict(source: str, options: dict[str, Any]) -> None:
    state = reference_state(source, options)
    fusion = interop.from_reference(options, state, source=source, dtype=torch.float64)
    options_back, state_back = interop.to_reference(fusion, source=source)
    kept = state
    sizes = options.get("mm_dim"), options.get("chunks")
    if canonical_kind(options["type"]) == "block" and reference_chunk_sizes(*sizes)[-1] == 0:
        # The reference's empty last chunk holds nothing; fusionlib writes the split without it.
        assert options_back["chunks"] == options["chunks"] - 1
        empty = tuple(f"merge_linears{i}.{options['chunks'] - 1}." for i in (0, 1))
        kept = {key: tensor for key, tensor in state.items() if not key.startswith(empty)}
    assert state_back.keys() == kept.keys()
    for key, tensor in kept.items():
        assert state_back[key].dtype == tensor.dtype, key
        torch.testing.assert_close(state_back[key], tensor, rtol=1e-15, atol=0, msg=key)
    x0, x1 = _inputs(options)
    torch.testing.assert_close(
        reference_forward(source, options_back, state_back, x0, x1),
        reference_forward(source, options, state, x0, x1),
        rtol=1e-12,
        atol=1e-14,
    )


# (name, kwargs): fusionlib fusions with random weights, written out for the reference.
FUSIONS: list[tuple[str, dict[str, Any]]] = [
    ("block", {"mm_dim": 20, "chunks": 5, "rank": 3, "pos_norm": "after_cat"}),
    ("block", {"mm_dim": 12, "chunks": 3, "rank": 2, "shared": True}),
    ("block_tucker", {"mm_dim": 10, "chunks": 3}),
    ("mutan", {"mm_dim": 8, "rank": 2, "normalize": True}),
    ("tucker", {"mm_dim": 6, "shared": True}),
    ("mlb", {"mm_dim": 10}),  # no output activation: written out as activ_output=None
    ("linear_sum", {"mm_dim": 10, "activ_output": "relu"}),
    ("mfb", {"mm_dim": 6, "factor": 3, "normalize": True}),
    ("mfh", {"mm_dim": 6, "factor": 2}),
    ("mcb", {"mm_dim": 16}),
    ("cat_mlp", {"dimensions": (9, 4), "activ_hidden": "gelu"}),
]


WRITTEN = [
    (source, name, kwargs)
    for source in interop.SOURCES
    for name, kwargs in FUSIONS
    if name in DIALECTS[source].types
]


@pytest.mark.parametrize(("source", "name", "kwargs"), WRITTEN, ids=[f"{s}-{n}" for s, n, _ in WRITTEN])
def test_written_out_fusion_computes_the_same_in_the_reference(
    source: str, name: str, kwargs: dict[str, Any]
) -> None:
    dims = [6, 6] if kwargs.get("shared") else [7, 5]
    fusion = fl.create(name, dims, 3, **kwargs, dtype=torch.float64).eval()
    with torch.no_grad():
        for parameter in fusion.parameters():
            parameter.copy_(torch.randn_like(parameter) / 3)
    options, state = interop.to_reference(fusion, source=source)
    assert options["input_dims"] == dims
    assert options["output_dim"] == 3
    x0, x1 = _inputs(options)
    torch.testing.assert_close(
        reference_forward(source, options, state, x0, x1), fusion(x0, x1), rtol=1e-9, atol=1e-11
    )


def test_defaults_are_the_references() -> None:
    for source, found in DIALECTS.items():
        for kind, ref in found.types.items():
            assert dict(ref.defaults) == defaults(source, kind), (source, kind)
    assert set(DIALECTS["block"].types) == set(BLOCK_DEFAULTS)
    assert "mcb" not in DIALECTS["configilm"].types


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        ({"type": "mlb"}, {"name": "mlb", "mm_dim": 1200, "activ_output": "relu", "activ_input": "relu"}),
        ({"type": "mfb"}, {"mm_dim": 1200, "factor": 2, "activ_output": "relu", "dropout_pre_norm": 0.0}),
        ({"type": "mfh"}, {"order": 2, "activ_output": "relu", "dropout_pre_norm": 0.0}),
        ({"type": "mcb"}, {"mm_dim": 16000, "activ_output": "relu", "normalize": False}),
        ({"type": "block"}, {"mm_dim": 1600, "chunks": 20, "rank": 15, "normalize": True}),
        ({"type": "tucker", "input_dims": [4, 4], "shared": True}, {"mm_dim": 1600, "shared": False}),
        ({"type": "cat_mlp"}, {"name": "cat_mlp", "dimensions": [500, 500], "activ_hidden": "relu"}),
    ],
)
def test_fusion_config_fills_in_the_reference_defaults(
    options: dict[str, Any], expected: dict[str, Any]
) -> None:
    config = interop.fusion_config({"input_dims": [4, 3], "output_dim": 2, **options})
    assert {key: config[key] for key in expected} == expected
    fl.get_fusion_class(config["name"]).resolve_hyperparameters(
        config["input_dims"],
        config["output_dim"],
        **{k: v for k, v in config.items() if k not in ("name", "input_dims", "output_dim")},
    )


def test_reference_chunk_sizes() -> None:
    assert reference_chunk_sizes(1600, 18) == [89] * 17 + [87]  # fusion_landscape.md, section 1.5
    assert reference_chunk_sizes(20, 6) == [4, 4, 4, 4, 4, 0]
    assert reference_chunk_sizes(10, 7) == [2, 2, 2, 1, 1, 1, 1]
    assert reference_chunk_sizes(20, 20) == [1] * 20


def test_a_model_checkpoint_converts_under_a_prefix() -> None:
    options = {"type": "block", "input_dims": [7, 5], "output_dim": 3, "mm_dim": 12, "chunks": 3, "rank": 2}
    fusion_state = reference_state("block", options)
    checkpoint = {"encoder.weight": torch.randn(7, 7, dtype=torch.float64)}
    checkpoint.update({f"head.fusion.{k}": v for k, v in fusion_state.items()})
    checkpoint["head.classifier.weight"] = torch.eye(3, dtype=torch.float64)
    checkpoint["head.classifier.bias"] = torch.zeros(3, dtype=torch.float64)

    converted = interop.convert_state_dict(options, checkpoint, prefix="head.fusion.")
    assert converted["encoder.weight"] is checkpoint["encoder.weight"]
    assert converted["head.classifier.bias"] is checkpoint["head.classifier.bias"]
    assert next(iter(converted)) == "encoder.weight"
    assert list(converted)[-1] == "head.classifier.bias"

    model = torch.nn.ModuleDict(
        {
            "encoder": torch.nn.Linear(7, 7, bias=False),
            "head": torch.nn.ModuleDict(
                {"fusion": fl.create(**interop.fusion_config(options)), "classifier": torch.nn.Linear(3, 3)}
            ),
        }
    ).double()
    model.load_state_dict(converted, strict=True)
    x0, x1 = _inputs(options)
    model.eval()
    expected = reference_forward("block", options, fusion_state, x0, x1)
    torch.testing.assert_close(model.head.fusion(x0, x1), expected, rtol=1e-9, atol=1e-11)

    fusion = interop.from_reference(options, checkpoint, prefix="head.fusion.", dtype=torch.float64).eval()
    torch.testing.assert_close(fusion(x0, x1), expected, rtol=1e-9, atol=1e-11)

    back = interop.reference_state_dict(model.head.fusion, converted, prefix="head.fusion.")
    assert back.keys() == checkpoint.keys()
    for key, tensor in checkpoint.items():
        torch.testing.assert_close(back[key], tensor, rtol=0, atol=0, msg=key)


def test_checkpoints_survive_torch_save(tmp_path) -> None:
    options = {"type": "mutan", "input_dims": [6, 6], "output_dim": 3, "mm_dim": 8, "rank": 2, "shared": True}
    fusion = interop.from_reference(options, reference_state("block", options), dtype=torch.float64).eval()
    path = tmp_path / "reference.pt"
    torch.save(interop.reference_state_dict(fusion), path)
    loaded = torch.load(path, weights_only=True)
    again = interop.from_reference(interop.reference_options(fusion), loaded, dtype=torch.float64).eval()
    x0, x1 = _inputs(options)
    torch.testing.assert_close(again(x0, x1), fusion(x0, x1), rtol=0, atol=0)


def test_from_reference_builds_in_the_requested_dtype_and_mode() -> None:
    options = {"type": "mcb", "input_dims": [7, 5], "output_dim": 3, "mm_dim": 16}
    fusion = interop.from_reference(options, reference_state("block", options), dtype=torch.float32)
    assert fusion.linear_out.weight.dtype == torch.float32
    assert fusion.sketch_hashes_0.dtype == torch.long
    assert isinstance(fusion, fl.MCB)
    assert fusion.activ_output == "relu"
