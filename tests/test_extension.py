"""A new fusion is one class: the registry, the contract suite, the strategies, the benchmark and the
documentation find it; old checkpoints and old option names keep working."""

from __future__ import annotations

import functools
import importlib.util
import inspect
import re
import warnings
from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import Tensor, nn

import fusionlib as fl
from fusionlib import options
from fusionlib.bench import PRESETS, run_benchmark
from fusionlib.bench.cli import main as bench_main
from fusionlib.layers import InputProjections
from fusionlib.plain import copy_linear, copy_linears
from fusionlib.testing import assert_fusion_contract, fusion_configs, fusion_hyperparameters
from fusionlib.testing.tolerances import fusion_tolerance

ROOT = Path(__file__).resolve().parents[1]
OLD_STATE_DICTS = Path(__file__).parent / "data" / "fusionlib-0.1-state-dicts.pt"


class ElementwiseMax(fl.Fusion):
    """Elementwise max of the projections: $z = \\max_i (W_i x_i + b_i)$, then the output layer."""

    mm_dim: int = options.size(
        default=32,
        doc="width of the projections",
        role=("projection_width", "merged_width"),
        examples=(1, 3, 8),
    )
    dropout_input: float = options.probability(
        default=0.0, doc="dropout on each projection", role="input_dropout"
    )
    activ_output: str | None = options.activation(
        default=None, doc="activation on the output", role="output_activation"
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 8}  # noqa: RUF012
    benchmark_settings = {"beef": {"mm_dim": 24}, "vqa": "not at this scale"}  # noqa: RUF012

    projections: InputProjections
    linear_out: nn.Linear

    def merge(self, projected: list[Tensor]) -> Tensor:
        return functools.reduce(torch.maximum, projected)

    def plain_formulation(self) -> nn.Module:
        return PlainElementwiseMax(self)


class PlainElementwiseMax(nn.Module):
    def __init__(self, fusion: ElementwiseMax) -> None:
        super().__init__()
        self.projections = copy_linears(fusion.projections.linears)
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)

    def forward(self, *inputs: Tensor) -> Tensor:
        stacked = torch.stack([p(x) for p, x in zip(self.projections, inputs)])
        return self.linear_out(stacked.max(0).values)


@pytest.fixture
def registered():
    """ElementwiseMax in the registry for one test (registering at import would change what the other
    tests, collected first, parametrise over)."""
    fl.register("elementwise_max")(ElementwiseMax)
    yield "elementwise_max"
    fl.unregister("elementwise_max")


def test_the_declared_options_are_the_constructor(registered):
    parameters = inspect.signature(ElementwiseMax).parameters
    assert list(parameters) == [
        "input_dims",
        "output_dim",
        "mm_dim",
        "dropout_input",
        "activ_output",
        "missing_inputs",
        "modality_dropout",
        "device",
        "dtype",
    ]
    assert parameters["mm_dim"].default == 32
    fusion = fl.create(registered, input_dims=(6, 9), output_dim=5)
    assert fusion.hyperparameters() == {"mm_dim": 32, "dropout_input": 0.0, "activ_output": None}
    assert "mm_dim: width of the projections (default ``32``)." in ElementwiseMax.__doc__
    with pytest.raises(ValueError, match=r"ElementwiseMax: mm_dim must be >= 1, got 0"):
        ElementwiseMax((6, 9), 5, mm_dim=0)
    with pytest.raises(TypeError, match=r"unknown option 'mm_dims' \(did you mean 'mm_dim'\?\)"):
        ElementwiseMax((6, 9), 5, mm_dims=3)


def test_the_skeleton_applies_the_declared_slots(registered):
    fusion = ElementwiseMax((6, 9), 5, mm_dim=4, activ_output="sigmoid", dtype=torch.float64).eval()
    x, y = torch.randn(3, 6, dtype=torch.float64), torch.randn(3, 9, dtype=torch.float64)
    (wx, bx), (wy, by) = ((lin.weight, lin.bias) for lin in fusion.projections.linears)
    expected = torch.sigmoid(fusion.linear_out(torch.maximum(x @ wx.T + bx, y @ wy.T + by)))
    torch.testing.assert_close(fusion(x, y), expected)
    assert fusion.pre_lin_dropout is None  # undeclared slots are absent
    assert fusion.input_activation is None


def test_the_contract_suite_picks_it_up(registered):
    assert_fusion_contract(functools.partial(fl.create, registered, **ElementwiseMax.small_config))


@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_the_strategies_draw_its_declared_examples(data):
    fl.register("elementwise_max")(ElementwiseMax)
    try:
        hp = data.draw(fusion_hyperparameters("elementwise_max", (4, 7, 2)))
        assert hp["mm_dim"] in (1, 3, 8)
        assert hp["dropout_input"] in (0.0, 0.1)
        config = data.draw(fusion_configs(names=["elementwise_max"]))
        fusion = fl.create(**config)
        assert fusion.hyperparameters() == {k: v for k, v in config.items() if k in ElementwiseMax.options}
    finally:
        fl.unregister("elementwise_max")


def test_the_benchmark_picks_it_up(registered, capsys):
    assert PRESETS["beef"].hyperparameters(registered) == {"mm_dim": 24}
    assert PRESETS["vqa"].unsupported[registered] == "not at this scale"
    report = run_benchmark(
        [registered], preset="beef", batches=[2], passes=["forward"], compare_naive=True,
        min_run_time=0.01, measure_peak=False, progress=False,
    )  # fmt: skip
    (row,) = report.results
    assert row["parameters"] == (26 + 1) * 24 + (256 + 1) * 24 + (24 + 1) * 7  # the preset's (26, 256) -> 7
    assert row["outputs_match"] is True
    assert row["speedup"] > 0
    assert row["gflop"] is None  # no flops(): latency and memory without the FLOP columns
    assert bench_main([registered, "--batch", "1", "--pass", "forward", "--min-run-time", "0.01",
                       "--no-peak", "--no-progress"]) == 0  # fmt: skip
    assert "elementwise_max" in capsys.readouterr().out


def test_error_messages_that_list_fusions_include_it(registered):
    with pytest.raises(ValueError, match=r"use an n-ary fusion for more: .*ElementwiseMax"):
        fl.Tucker((3, 4, 5), 2)


def test_the_bench_command_imports_a_users_module(tmp_path, monkeypatch, capsys):
    (tmp_path / "user_fusions.py").write_text(
        "import fusionlib as fl\n"
        "from tests.test_extension import ElementwiseMax\n"
        "fl.register('elementwise_max')(ElementwiseMax)\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(ROOT))
    try:
        code = bench_main(["elementwise_max", "--import", "user_fusions", "--batch", "1", "--pass", "forward",
                           "--min-run-time", "0.01", "--no-peak", "--no-progress"])  # fmt: skip
    finally:
        fl.unregister("elementwise_max")
    assert code == 0
    assert "elementwise_max" in capsys.readouterr().out


def test_a_bench_import_that_fails_is_named(capsys):
    assert bench_main(["mlb", "--import", "no_such_module_here", "--no-peak"]) == 2
    assert "--import no_such_module_here: ModuleNotFoundError" in capsys.readouterr().err


# ------------------------------------------------------------------------------ the built-in fusions
def _docs_hook() -> Any:
    spec = importlib.util.spec_from_file_location("fusion_pages", ROOT / "docs" / "hooks" / "fusion_pages.py")
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_every_built_in_fusion_has_a_page_in_the_derived_navigation():
    nav = _docs_hook().fusion_nav(ROOT / "docs")
    assert [next(iter(entry.values())) for entry in nav] == [
        f"fusions/{name}.md" for name in fl.list_fusions()
    ]
    for name in fl.list_fusions():
        assert "<!-- fusion:options -->" in (ROOT / "docs" / "fusions" / f"{name}.md").read_text()


def test_the_generated_tables_list_every_fusion_and_option():
    hook = _docs_hook()
    table, options_table = hook.fusion_table(), hook.options_table()
    for name in fl.list_fusions():
        cls = fl.get_fusion_class(name)
        assert f"| [`{name}`]({name}.md) | `{cls.__name__}` |" in table
        for option_name, option in cls.options.items():
            row = next(line for line in options_table.splitlines() if line.startswith(f"| `{option_name}` |"))
            cell = next(part for part in row.split("<br>") if f"[`{name}`]" in part)
            assert f"`{option.default!r}`" in cell
    own = hook.own_options("mfh")
    assert "`dropout_pre_lin` (now `dropout_pre_norm`)" in own


# ------------------------------------------------------------------------------------ old checkpoints
@pytest.mark.parametrize("name", sorted(torch.load(OLD_STATE_DICTS, weights_only=True)))
def test_state_dicts_saved_by_fusionlib_0_1_load_and_compute_the_same(name):
    # Saved with the code of commit 157feaa (fusionlib 0.1: Bilinear's bias_vector, the options in their
    # old order): loaded into today's fusion, the same outputs.
    saved = torch.load(OLD_STATE_DICTS, weights_only=True)[name]
    fusion = fl.create(name, **saved["config"], dtype=torch.float64).eval()
    fusion.load_state_dict(saved["state_dict"])
    with torch.no_grad():
        # Saved on another machine: its kernels rounded differently (float64, this fusion's sums).
        tolerance = fusion_tolerance(fusion, torch.float64)
        tolerance.assert_close(fusion(*saved["inputs"]), saved["output"], f"{name} against its stored output")


def test_an_old_state_dict_loads_inside_a_model():
    saved = torch.load(OLD_STATE_DICTS, weights_only=True)["mfh"]
    model = nn.Sequential()
    model.add_module("head", fl.create("mfh", **saved["config"], dtype=torch.float64).eval())
    model.load_state_dict({f"head.{key}": value for key, value in saved["state_dict"].items()})
    with torch.no_grad():
        tolerance = fusion_tolerance(model.head, torch.float64)
        tolerance.assert_close(model.head(*saved["inputs"]), saved["output"], "mfh against its stored output")


def test_the_former_option_name_still_works_with_a_warning():
    with pytest.warns(
        FutureWarning, match="MFH: the option 'dropout_pre_lin' is now called 'dropout_pre_norm'"
    ):
        fusion = fl.MFH((6, 9), 5, mm_dim=4, dropout_pre_lin=0.25)
    assert fusion.hyperparameters()["dropout_pre_norm"] == 0.25
    assert "dropout_pre_lin" not in fusion.config()
    old_config = {"name": "mfh", "input_dims": [6, 9], "output_dim": 5, "mm_dim": 4, "dropout_pre_lin": 0.25}
    with pytest.warns(FutureWarning, match="'dropout_pre_lin' is now called 'dropout_pre_norm'"):
        rebuilt = fl.create(**old_config)
    assert rebuilt.config() == fusion.config()
    with pytest.raises(
        TypeError, match=re.escape("'dropout_pre_lin' is the former name of 'dropout_pre_norm'")
    ):
        fl.MFH((6, 9), 5, dropout_pre_lin=0.1, dropout_pre_norm=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fl.MFH((6, 9), 5, mm_dim=4, dropout_pre_norm=0.25)  # the new name: no warning
