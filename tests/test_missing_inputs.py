"""Absent inputs (``missing_inputs=True``): the guarantees over every fusion, each fusion's documented
handling against its formula, modality dropout, refusals, counts, compile, export and ONNX."""

from __future__ import annotations

import warnings

import pytest
import torch

import fusionlib as fl
from fusionlib.testing.tolerances import fusion_tolerance, rounding_tolerance

from .configs import BINARY, SMALL, three_inputs
from .conftest import import_extra

NAMES = fl.list_fusions()
# Every pattern of two inputs, and the rows of a three-input call.
TWO = torch.tensor([[True, True], [True, False], [False, True], [False, False]] * 2)
THREE = torch.tensor([[1, 1, 1], [1, 0, 1], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 0, 0]], dtype=torch.bool)


def build(config, **changes):
    torch.manual_seed(0)
    fusion = fl.create(**{**config, "missing_inputs": True, **changes}).double().eval()
    with torch.no_grad():  # placeholders away from 0, so that a test can tell them from zero-filling
        for placeholder in fusion.placeholders.values():
            placeholder.normal_()
    return fusion


def inputs_for(fusion, rows, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return [torch.randn(rows, d, dtype=torch.float64, generator=generator) for d in fusion.input_dims]


def poisoned(inputs, present):
    """The inputs with every absent value replaced by NaN."""
    out = [x.clone() for x in inputs]
    for index, x in enumerate(out):
        x[~present[:, index]] = float("nan")
    return out


def configs():
    yield from ((name, SMALL[name], TWO) for name in NAMES)
    yield from ((name, three_inputs(name), THREE) for name in NAMES if name not in BINARY)


@pytest.mark.parametrize(
    ("name", "config", "present"), list(configs()), ids=lambda v: v if isinstance(v, str) else ""
)
def test_a_samples_output_does_not_depend_on_its_absent_inputs(name, config, present):
    fusion = build({"name": name, **config})
    xs = inputs_for(fusion, len(present))
    expected = fusion(*xs, present=present)
    other = [torch.where(present[:, i : i + 1], x, 100 * torch.randn_like(x)) for i, x in enumerate(xs)]
    torch.testing.assert_close(fusion(*other, present=present), expected, rtol=0, atol=0)
    nan = poisoned(xs, present)
    assert torch.equal(fusion(*nan, present=present), expected)
    assert torch.isfinite(expected).all()
    # Row by row, the same as that row alone: the mask is per sample.
    for row in range(len(present)):
        alone = fusion(*(x[row : row + 1] for x in xs), present=present[row])
        torch.testing.assert_close(alone, expected[row : row + 1])


@pytest.mark.parametrize(
    ("name", "config", "present"), list(configs()), ids=lambda v: v if isinstance(v, str) else ""
)
def test_gradients_stay_finite_and_absent_values_get_none(name, config, present):
    fusion = build({"name": name, **config}).train()
    # Dropout off: the comparison is of gradients, not of random masks.
    for module in fusion.modules():
        if isinstance(module, torch.nn.Dropout):
            module.p = 0.0
    xs = [x.requires_grad_(True) for x in poisoned(inputs_for(fusion, len(present)), present)]
    fusion(*xs, present=present).sum().backward()
    for index, x in enumerate(xs):
        assert torch.isfinite(x.grad).all()
        assert torch.all(x.grad[~present[:, index]] == 0)
    for name_, parameter in fusion.named_parameters():
        assert parameter.grad is None or torch.isfinite(parameter.grad).all(), name_


@pytest.mark.parametrize("name", NAMES)
def test_none_is_an_input_absent_from_the_whole_batch(name):
    fusion = build({"name": name, **SMALL[name]})
    x, y = inputs_for(fusion, 5)
    torch.testing.assert_close(
        fusion(x, None), fusion(x, torch.randn_like(y), present=torch.tensor([True, False]))
    )
    torch.testing.assert_close(fusion(None, y), fusion(x * 3, y, present=torch.tensor([False, True])))
    both = torch.tensor([[True, False]] * 5)
    torch.testing.assert_close(fusion(x, None, present=both), fusion(x, y, present=both))
    with pytest.raises(ValueError, match="every input is None"):
        fusion(None, None)


@pytest.mark.parametrize(
    "name", [n for n in NAMES if fl.get_fusion_class(n).placeholder_indices(2) == (0, 1)]
)
def test_a_placeholder_fusion_fuses_the_placeholder_in_place_of_the_absent_input(name):
    fusion = build({"name": name, **SMALL[name]})
    x, y = inputs_for(fusion, 3)
    stand_in = fusion.placeholders["1"].expand_as(y)
    torch.testing.assert_close(fusion(x, None), fusion(x, stand_in, present=torch.tensor([True, True])))
    assert fl.count_parameters(fusion) == fl.count_parameters(fl.create(name, **SMALL[name])) + sum(
        fusion.input_dims
    )


def test_linear_sum_sums_only_the_present_inputs():
    fusion = build({"name": "linear_sum", **SMALL["linear_sum"], "normalize": False})
    x, y = inputs_for(fusion, 4)
    w_x, w_y = fusion.projections.linears
    relu = torch.relu
    expected = fusion.linear_out(relu(w_x(x)))
    torch.testing.assert_close(fusion(x, None), expected)
    both = fusion.linear_out(relu(w_x(x)) + relu(w_y(y)))
    torch.testing.assert_close(
        fusion(x, y, present=torch.tensor([[True, False], [True, True]] * 2)),
        torch.stack([expected[0], both[1], expected[2], both[3]]),
    )


def test_gmu_mixes_with_its_gates_renormalised_over_the_present_inputs():
    fusion = build({"name": "gmu", **SMALL["gmu"], "dropout_input": 0.0})
    x, y = inputs_for(fusion, 4)
    h_x = torch.tanh(x @ fusion.projections.linears[0].weight.T)
    torch.testing.assert_close(fusion(x, None), h_x)  # the present projection as it is
    torch.testing.assert_close(fusion(x, y, present=torch.tensor([False, False])), torch.zeros_like(h_x))
    gates = fusion.gates(x, y, present=torch.tensor([True, False]))
    torch.testing.assert_close(gates[:, 0], torch.ones_like(h_x))
    torch.testing.assert_close(gates[:, 1], torch.zeros_like(h_x))
    three = build({"name": "gmu", **three_inputs("gmu"), "dropout_input": 0.0})
    a, b, c = inputs_for(three, 4)
    # The gate reads every projection; an absent input's is that of 0 (tanh(W 0) = 0, no bias).
    full = three.gates(a, torch.zeros_like(b), c)  # (4, 3, o)
    expected = full[:, [0, 2]] / full[:, [0, 2]].sum(1, keepdim=True)
    hidden = [torch.tanh(v @ w.weight.T) for v, w in zip((a, c), three.projections.linears[::2])]
    torch.testing.assert_close(three(a, None, c), expected[:, 0] * hidden[0] + expected[:, 1] * hidden[1])


@pytest.mark.parametrize(
    ("dtype", "autocast", "logit"),
    [(torch.float32, False, 120.0), (torch.float64, False, 800.0), (torch.float32, True, 120.0)],
)
@pytest.mark.parametrize("absent", [0, 1])
def test_gmu_keeps_the_present_input_where_its_gate_saturates(dtype, autocast, logit, absent):
    # The present input's gate sigmoid(l) or 1 - sigmoid(l) rounds to 0 at these logits; renormalising
    # that product gave 0 / 0 and a zero output instead of the present input's projection.
    torch.manual_seed(0)
    fusion = fl.create("gmu", (6, 9), 5, missing_inputs=True, bias=True, dtype=dtype).eval()
    with torch.no_grad():
        fusion.gate.weight.zero_()
        fusion.gate.bias.fill_(logit if absent == 0 else -logit)  # the present input's gate rounds to 0
    inputs = [torch.randn(4, 6, dtype=dtype), torch.randn(4, 9, dtype=dtype)]
    kept = 1 - absent
    expected = torch.tanh(fusion.projections.linears[kept](inputs[kept]).double())
    present = torch.tensor([absent == 1, absent == 0])
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        out = fusion(*inputs, present=present)
        gates = fusion.gates(*inputs, present=present)
    computed_in = torch.bfloat16 if autocast else dtype
    rounding_tolerance(computed_in, terms=9, roundings=4).assert_close(out.double(), expected, "GMU output")
    assert torch.equal(gates[:, kept].double(), torch.ones(4, 5, dtype=torch.float64))
    assert torch.equal(gates[:, absent].double(), torch.zeros(4, 5, dtype=torch.float64))


def test_gmu_gradients_stay_finite_with_no_input_present():
    fusion = fl.create("gmu", (6, 9), 5, missing_inputs=True)
    x, y = torch.randn(3, 6, requires_grad=True), torch.randn(3, 9, requires_grad=True)
    out = fusion(x, y, present=torch.tensor([[False, False], [True, False], [True, True]]))
    assert torch.equal(out[0], torch.zeros(5))
    out.sum().backward()
    for parameter in fusion.parameters():
        assert torch.isfinite(parameter.grad).all()


@pytest.mark.parametrize("name", ["tfn", "lmf"])
def test_tfn_and_lmf_drop_an_absent_input_from_the_outer_product(name):
    fusion = build({"name": name, **SMALL[name]})
    x, y = inputs_for(fusion, 3)
    # [1; 0] keeps only the constant: the same as the input 0, which is TFN's own model of "absent".
    torch.testing.assert_close(fusion(x, None), fusion(x, torch.zeros_like(y)))
    assert fl.count_parameters(fusion) == fl.count_parameters(fl.create(name, **SMALL[name]))


@pytest.mark.parametrize("channel_dim", [-1, 1])
def test_film_passes_the_features_unchanged_without_context_and_modulates_a_placeholder_without_features(
    channel_dim,
):
    config = {"input_dims": (4, 6), "output_dim": 4, "channel_dim": channel_dim}
    fusion = build({"name": "film", **config})
    features = (
        torch.randn(3, 4, dtype=torch.float64)
        if channel_dim == -1
        else torch.randn(3, 4, 5, 2, dtype=torch.float64)
    )
    context = torch.randn(3, 6, dtype=torch.float64)
    torch.testing.assert_close(fusion(features, None), features)
    placeholder = fusion.placeholders["0"]
    stand_in = (
        placeholder.expand_as(features)
        if channel_dim == -1
        else placeholder.view(4, 1, 1).expand_as(features)
    )
    absent = fusion(features, context, present=torch.tensor([False, True]))
    torch.testing.assert_close(absent, fusion(stand_in.contiguous(), context))
    rows = torch.tensor([[True, True], [True, False], [False, True]])
    mixed = fusion(features, context, present=rows)
    torch.testing.assert_close(mixed[0], fusion(features, context)[0])
    torch.testing.assert_close(mixed[1], features[1])
    torch.testing.assert_close(mixed[2], absent[2])


def test_modality_dropout_drops_inputs_at_its_rate_in_training_only():
    fusion = build({"name": "linear_sum", **SMALL["linear_sum"], "normalize": False}, modality_dropout=0.3)
    x, y = inputs_for(fusion, 4000)
    fusion.eval()
    torch.testing.assert_close(fusion(x, y), fusion(x, y, present=torch.tensor([True, True])))
    fusion.train()
    torch.manual_seed(1)
    dropped = fusion(x, y)
    w_x, w_y = fusion.projections.linears
    parts = [torch.relu(w_x(x)), torch.relu(w_y(y))]
    # Which inputs each row kept, read back from the output (each pattern gives a different output).
    outputs = {pattern: fusion.linear_out(sum((p for p, keep in zip(parts, pattern) if keep), torch.zeros_like(parts[0]))) for pattern in [(1, 1), (1, 0), (0, 1), (0, 0)]}  # fmt: skip
    found = {p: torch.isclose(dropped, out).all(-1) for p, out in outputs.items()}
    assert torch.stack(list(found.values())).sum(0).eq(1).all()  # every row matches exactly one pattern
    kept_x = (found[(1, 1)] | found[(1, 0)]).double().mean().item()
    kept_y = (found[(1, 1)] | found[(0, 1)]).double().mean().item()
    assert 0.66 < kept_x < 0.74
    assert 0.66 < kept_y < 0.74
    assert 0.45 < found[(1, 1)].double().mean().item() < 0.53  # independent: 0.7 * 0.7


def test_without_missing_inputs_absent_inputs_are_refused_and_counts_unchanged():
    block = fl.create("block", (26, 256), 7, mm_dim=256, chunks=5, rank=5)
    assert fl.count_parameters(block) == 208263
    assert (
        fl.BLOCK.num_parameters((26, 256), 7, mm_dim=256, chunks=5, rank=5, missing_inputs=True)
        == 208263 + 282
    )
    x, y = torch.randn(2, 26), torch.randn(2, 256)
    with pytest.raises(
        ValueError, match=r"input 1 is None; an absent input needs the fusion built with missing_inputs=True"
    ):
        block(x, None)
    with pytest.raises(
        ValueError,
        match=r"present= marks absent inputs, which needs the fusion built with missing_inputs=True",
    ):
        block(x, y, present=torch.tensor([True, False]))
    with pytest.raises(
        ValueError, match=r"modality_dropout=0.2 drops whole inputs, which needs missing_inputs=True"
    ):
        fl.create("block", (26, 256), 7, modality_dropout=0.2)
    missing = fl.create("mlb", (26, 256), 7, mm_dim=8, missing_inputs=True)
    with pytest.raises(
        TypeError,
        match=r"present must be a bool tensor of shape \(\*, 2\), got a tensor of dtype int64 and shape \(2,\); "
        r"a mask of 0 and 1 converts with present.bool\(\)$",
    ):
        missing(x, y, present=torch.tensor([1, 0]))
    big = torch.zeros(1000, 2, dtype=torch.bool)
    with pytest.raises(
        ValueError, match=r"missing_inputs=True.*got present= a tensor of dtype bool and shape \(1000, 2\)$"
    ):
        fl.create("mlb", (26, 256), 7, mm_dim=8)(x, y, present=big)  # the values are not printed
    with pytest.raises(
        ValueError, match=r"present must have shape \(\*, 2\), one column per input, got \(2, 3\)"
    ):
        missing(x, y, present=torch.ones(2, 3, dtype=torch.bool))


def test_config_and_state_dict_carry_the_placeholders():
    fusion = build({"name": "block", **SMALL["block"]}, modality_dropout=0.1)
    config = fusion.config()
    assert config["missing_inputs"] is True
    assert config["modality_dropout"] == 0.1
    again = fl.create(**config).double()
    again.load_state_dict(fusion.state_dict())
    x, _ = inputs_for(fusion, 3)
    torch.testing.assert_close(again.eval()(x, None), fusion(x, None))
    assert "placeholders.1" in fusion.state_dict()


@pytest.mark.parametrize("name", NAMES)
def test_compiles_with_fullgraph_with_the_mask_as_an_input(name):
    import torch._dynamo

    torch._dynamo.reset()
    fusion = build({"name": name, **SMALL[name]}).float()
    x, y = (t.float() for t in inputs_for(fusion, 8))
    compiled = torch.compile(fusion, backend="aot_eager", fullgraph=True)
    present = TWO
    expected = fusion(x, y, present=present)
    fusion_tolerance(fusion, torch.float32).assert_close(
        compiled(x, y, present=present), expected, "compiled"
    )
    torch._dynamo.reset()


def exported_with_mask(name):
    fusion = build({"name": name, **SMALL[name]}).float()
    x, y = (t.float() for t in inputs_for(fusion, 8))
    batch = torch.export.Dim("batch", min=1, max=1024)
    shapes = {"inputs": ({0: batch}, {0: batch}), "present": {0: batch}}
    return fusion, (x, y), shapes


@pytest.mark.parametrize("name", NAMES)
def test_torch_export_with_the_mask_as_an_input(name):
    fusion, inputs, shapes = exported_with_mask(name)
    program = torch.export.export(fusion, inputs, {"present": TWO}, dynamic_shapes=shapes)
    exported = program.module()
    for rows in (1, 5):
        xs = [x[:rows] for x in inputs]
        mask = torch.rand(rows, 2) > 0.5
        torch.testing.assert_close(exported(*xs, present=mask), fusion(*xs, present=mask))


@pytest.mark.onnx
@pytest.mark.parametrize("name", NAMES)
def test_onnx_with_the_mask_as_an_input_matches_onnxruntime(name, tmp_path):
    onnxruntime = import_extra("onnxruntime", "onnx")
    import_extra("onnxscript", "onnx")
    fusion, inputs, shapes = exported_with_mask(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(fusion, inputs, kwargs={"present": TWO}, dynamo=True, dynamic_shapes=shapes, verbose=False)  # fmt: skip
    path = tmp_path / f"{name}.onnx"
    program.save(str(path))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    mask = torch.rand(8, 2) > 0.5
    feeds = {arg.name: value.numpy() for arg, value in zip(session.get_inputs(), (*inputs, mask))}
    (out,) = session.run(None, feeds)
    # As test_export's ONNX check: another FFT and GEMM order (MCB) moves float32 rounding.
    expected = fusion(*inputs, present=mask)
    fusion_tolerance(fusion, torch.float32).assert_close(torch.from_numpy(out), expected, "onnxruntime")


class ReadsAbsentValues(fl.Fusion):
    """A fusion whose fuse_absent forgets to replace the absent values: the contract must catch it."""

    mm_dim: int = fl.options.size(default=8, doc="width", role=("projection_width", "merged_width"))

    def merge(self, projected):
        return projected[0] * projected[1]

    def fuse_absent(self, inputs, present):
        return self.fusion_forward(*inputs)


def test_the_contract_catches_a_fusion_that_reads_its_absent_inputs():
    from fusionlib.testing.contract import check_absent_inputs

    with pytest.raises(AssertionError, match="NaN in absent inputs reached the output"):
        check_absent_inputs(lambda: ReadsAbsentValues((6, 9), 5, missing_inputs=True))
    check_absent_inputs(lambda: ReadsAbsentValues((6, 9), 5))  # refuses None, as it should


def test_the_repr_shows_missing_inputs_and_modality_dropout():
    built = fl.create("mlb", (3, 4), 2, mm_dim=6, missing_inputs=True, modality_dropout=0.1)
    assert "missing_inputs=True, modality_dropout=0.1" in repr(built).replace("\n  ", " ")
    assert "missing_inputs" not in repr(fl.create("mlb", (3, 4), 2, mm_dim=6))
