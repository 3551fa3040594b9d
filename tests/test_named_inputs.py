"""Named modalities: ``input_dims={name: size}`` and calls by name, for every registered fusion; the
refusals, absent inputs by key, config, counts, compile, export and ONNX with named graph inputs."""

from __future__ import annotations

import json
import warnings

import pytest
import torch

import fusionlib as fl
from fusionlib.testing import make_inputs

from .configs import BINARY, SMALL, three_inputs
from .conftest import import_extra

NAMES = fl.list_fusions()
MODALITIES = ("video", "trajectory", "audio")


def named(name, config):
    """``fl.create``'s arguments for fusion ``name`` at ``config``, its inputs named (as many names as sizes)."""
    return {**config, "name": name, "input_dims": dict(zip(MODALITIES, config["input_dims"]))}


def build(config, **changes):
    torch.manual_seed(0)
    return fl.create(**{**config, **changes}).double().eval()


def by_name(fusion, inputs):
    return dict(zip(fusion.input_names, inputs))


@pytest.mark.parametrize("name", NAMES)
def test_a_call_by_name_in_any_order_is_the_positional_call_bit_for_bit(name):
    sizes = SMALL[name] if name in BINARY else three_inputs(name)
    fusion = build(named(name, sizes))
    inputs = make_inputs(fusion, (4,), dtype=torch.float64)
    expected = fusion(*inputs)
    given = by_name(fusion, inputs)
    reversed_order = dict(reversed(list(given.items())))
    assert list(reversed_order) != list(fusion.input_names)
    assert torch.equal(fusion(reversed_order), expected)
    assert torch.equal(fusion(**reversed_order), expected)
    assert torch.equal(fusion([*inputs]), expected)
    # Names change nothing else: the same seed builds the same weights as the unnamed fusion.
    unnamed = build({**sizes, "name": name})
    assert torch.equal(unnamed(*inputs), expected)


@pytest.mark.parametrize("name", NAMES)
def test_the_config_round_trips_the_names_through_json(name):
    fusion = build(named(name, SMALL[name]))
    config = json.loads(json.dumps(fusion.config()))
    assert config["input_dims"] == dict(zip(MODALITIES, SMALL[name]["input_dims"]))
    rebuilt = fl.create(**config).double().eval()
    rebuilt.load_state_dict(fusion.state_dict())
    assert rebuilt.input_names == fusion.input_names
    inputs = by_name(fusion, make_inputs(fusion, (3,), dtype=torch.float64))
    assert torch.equal(rebuilt(inputs), fusion(inputs))
    assert "input_dims={'video': " in repr(fusion)


@pytest.mark.parametrize("name", NAMES)
def test_counts_take_the_named_sizes(name):
    config = dict(SMALL[name])
    cls = fl.get_fusion_class(name)
    dims, out = config.pop("input_dims"), config.pop("output_dim")
    names = dict(zip(MODALITIES, dims))
    assert cls.num_parameters(names, out, **config) == cls.num_parameters(dims, out, **config)
    assert cls.flops(names, out, 3, **config) == cls.flops(dims, out, 3, **config)
    assert fl.count_parameters(fl.create(name, names, out, **config)) == cls.num_parameters(
        names, out, **config
    )


def test_an_unknown_name_is_named_with_the_declared_ones():
    fusion = fl.create("mlb", input_dims={"video": 6, "trajectory": 9}, output_dim=4, mm_dim=8)
    v, t = torch.randn(2, 6), torch.randn(2, 9)
    with pytest.raises(
        ValueError, match=r"unknown input 'audio'; the declared inputs are 'video', 'trajectory'"
    ):
        fusion(video=v, trajectory=t, audio=t)
    with pytest.raises(ValueError, match=r"missing input 'trajectory' \(declared: 'video', 'trajectory'\)"):
        fusion({"video": v})
    with pytest.raises(TypeError, match="by position or by name, not both"):
        fusion(v, trajectory=t)
    with pytest.raises(
        ValueError, match=r"input 'trajectory' must have last dimension 9 \(input_dims\['trajectory'\]\)"
    ):
        fusion(video=v, trajectory=torch.randn(2, 8))
    with pytest.raises(ValueError, match=r"present= marks absent inputs, which needs .*missing_inputs=True"):
        fusion(video=v, trajectory=t, present={"video": torch.ones(2, dtype=torch.bool)})


def test_names_are_refused_where_the_fusion_has_none_and_where_they_are_not_names():
    unnamed = fl.create("mlb", input_dims=(6, 9), output_dim=4, mm_dim=8)
    with pytest.raises(TypeError, match=r"inputs by name need the modalities declared by name"):
        unnamed({"video": torch.randn(2, 6), "trajectory": torch.randn(2, 9)})
    with pytest.raises(ValueError, match=r"'present' cannot name a modality"):
        fl.create("mlb", input_dims={"present": 6, "video": 9}, output_dim=4)
    with pytest.raises(TypeError, match=r"names of input_dims must be non-empty strings, got 0"):
        fl.create("mlb", input_dims={0: 6, "video": 9}, output_dim=4)
    with pytest.raises(ValueError, match=r"input_dims"):
        fl.create("mlb", input_dims={"video": 6}, output_dim=4)  # one input, as for sizes


@pytest.mark.parametrize("name", sorted(set(NAMES) - BINARY))
def test_a_missing_key_is_exactly_an_absent_input(name):
    torch.manual_seed(0)
    fusion = fl.create(**named(name, three_inputs(name)), missing_inputs=True).double().eval()
    with torch.no_grad():
        for placeholder in fusion.placeholders.values():
            placeholder.normal_()
    inputs = make_inputs(fusion, (4,), dtype=torch.float64)
    video, _, audio = inputs
    expected = fusion(video, None, audio)
    assert torch.equal(fusion({"audio": audio, "video": video}), expected)
    assert torch.equal(fusion(audio=audio, video=video, trajectory=None), expected)
    # present by key: the columns in the declared order, a name left out present in every sample.
    rows = torch.tensor([True, False, True, False])
    mask = torch.stack([torch.ones(4, dtype=torch.bool), rows, torch.ones(4, dtype=torch.bool)], dim=-1)
    assert torch.equal(
        fusion(by_name(fusion, inputs), present={"trajectory": rows}), fusion(*inputs, present=mask)
    )
    with pytest.raises(ValueError, match=r"present names unknown input 'lidar'"):
        fusion(by_name(fusion, inputs), present={"lidar": rows})
    with pytest.raises(TypeError, match=r"present\['audio'\] must be a bool tensor"):
        fusion(by_name(fusion, inputs), present={"audio": rows.float()})


def test_compile_takes_a_call_by_name():
    import torch._dynamo

    torch._dynamo.reset()
    fusion = fl.create(
        "block", input_dims={"video": 6, "trajectory": 9}, output_dim=5, mm_dim=12, chunks=3, rank=2
    )
    fusion.eval()
    compiled = torch.compile(fusion, backend="aot_eager", fullgraph=True)
    inputs = by_name(fusion, make_inputs(fusion, (3,)))
    with torch.no_grad():
        expected = fusion(inputs)
        torch.testing.assert_close(compiled(inputs), expected)
        torch.testing.assert_close(compiled(**inputs), expected)
    torch._dynamo.reset()


def dynamic_batch_by_name(fusion):
    """``dynamic_shapes`` for a call of one mapping: ``forward``'s variadic ``inputs`` holds it."""
    batch = torch.export.Dim("batch", min=1, max=1024)
    return {"inputs": ({name: {0: batch} for name in fusion.input_names},)}


@pytest.mark.parametrize("name", ["block", "attention_sum", "deepset"])
def test_torch_export_takes_a_mapping_with_a_dynamic_batch(name):
    fusion = build(named(name, SMALL[name])).float()
    example = by_name(fusion, make_inputs(fusion, (4,)))
    program = torch.export.export(fusion, (example,), dynamic_shapes=dynamic_batch_by_name(fusion))
    for batch in (1, 7):
        inputs = by_name(fusion, make_inputs(fusion, (batch,), seed=batch))
        with torch.no_grad():
            torch.testing.assert_close(program.module()(inputs), fusion(inputs))


@pytest.mark.onnx
@pytest.mark.parametrize("name", ["block", "attention_sum", "deepset"])
def test_onnx_graph_inputs_carry_the_modality_names(name, tmp_path):
    onnxruntime = import_extra("onnxruntime", "onnx")
    import_extra("onnxscript", "onnx")
    fusion = build(named(name, SMALL[name])).float()
    example = by_name(fusion, make_inputs(fusion, (4,)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # The trailing {} is the exporter's keyword arguments, so the mapping stays the positional input.
        program = torch.onnx.export(
            fusion, (example, {}), dynamo=True, dynamic_shapes=dynamic_batch_by_name(fusion),
            input_names=list(fusion.input_names), output_names=["fused"], verbose=False,
        )  # fmt: skip
    path = tmp_path / f"{name}.onnx"
    program.save(str(path))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [arg.name for arg in session.get_inputs()] == list(fusion.input_names)
    inputs = by_name(fusion, make_inputs(fusion, (5,), seed=5))
    (out,) = session.run(None, {key: x.numpy() for key, x in reversed(list(inputs.items()))})
    with torch.no_grad():
        expected = fusion(inputs)
    tolerance = fl.testing.tolerances.fusion_tolerance(fusion, torch.float32)
    tolerance.assert_close(torch.from_numpy(out), expected, "onnxruntime")


def test_interop_names_a_reference_fusions_inputs_and_converts_a_named_one_back():
    from fusionlib import interop

    options = {"type": "block", "input_dims": [7, 5], "output_dim": 3, "mm_dim": 20, "chunks": 5, "rank": 3}
    plain = interop.from_reference(options)
    _, state = interop.to_reference(plain)
    named_fusion = interop.from_reference(options, state, input_names=("question", "image"))
    assert named_fusion.input_names == ("question", "image")
    q, v = torch.randn(2, 7), torch.randn(2, 5)
    plain.eval(), named_fusion.eval()
    assert torch.equal(named_fusion(image=v, question=q), plain(q, v))
    options_back, state_back = interop.to_reference(named_fusion)
    assert options_back["input_dims"] == [7, 5]
    assert all(torch.equal(state_back[key], value) for key, value in state.items())
    with pytest.raises(interop.InteropError, match=r"input_names must name each of the 2 inputs"):
        interop.from_reference(options, state, input_names=("question",))
