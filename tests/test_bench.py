"""The benchmark tool on tiny sizes: what it counts, the references it compares with, its files.

Nothing here asserts a timing: the numbers are checked for being measured, not for their size.
"""

from __future__ import annotations

import csv
import json
import sys

import pytest
import torch

import fusionlib as fl
import fusionlib.bench as bench_runner
from fusionlib.bench import PRESETS, Case, reference_for, run_benchmark
from fusionlib.bench.cli import main
from fusionlib.bench.memory import peak_step_memory, saved_for_backward
from fusionlib.testing.tolerances import fusion_tolerance

from .configs import SMALL


def test_memory_tracker_by_hand():
    a = torch.randn(1000)
    # a * 2 (4000 B) is alive while its product by 3 (4000 B) is computed, then freed.
    assert peak_step_memory(lambda: (a * 2) * 3, existing=[a]) == 8000
    b = torch.randn(1000, requires_grad=True)
    # Scaling saves nothing; relu keeps its output (4000 B); b itself is not counted.
    assert saved_for_backward(lambda: (b * 2).relu(), existing=[b]) == 4000


# A plain formulation is optional (docs/adding-a-fusion.md): the fusions that define one are checked.
WITH_PLAIN = [
    n
    for n in fl.list_fusions()
    if fl.get_fusion_class(n).plain_formulation is not fl.Fusion.plain_formulation
]


@pytest.mark.parametrize("name", WITH_PLAIN)
def test_each_reference_formulation_computes_the_same_function(name):
    fusion = fl.create(name, **SMALL[name]).double().eval()  # the references have no dropout
    reference = reference_for(fusion)
    inputs = [torch.randn(4, dim, dtype=torch.float64) for dim in fusion.input_dims]
    fusion_tolerance(fusion, torch.float64).assert_close(reference(*inputs), fusion(*inputs), f"plain {name}")


def test_rows_count_what_the_closed_forms_say():
    report = run_benchmark(
        ["block", "mlb"], preset="beef", batches=[1, 3], passes=["forward", "forward+backward"],
        compare_naive=True, min_run_time=0.01, measure_peak=False, progress=False,
    )  # fmt: skip
    assert len(report.results) == 2 * 2 * 2
    for row in report.results:
        settings = PRESETS["beef"].hyperparameters(row["fusion"])
        cls = fl.get_fusion_class(row["fusion"])
        flops = cls.flops((26, 256), 7, batch=row["batch"], **settings) * (
            3 if row["pass"] == "forward+backward" else 1
        )
        assert row["gflop"] == pytest.approx(flops / 1e9)
        assert row["parameters"] == fl.count_parameters(fl.create(row["fusion"], (26, 256), 7, **settings))
        assert row["median_ms"] > 0
        assert row["outputs_match"] is True
        assert row["speedup"] == pytest.approx(row["naive_median_ms"] / row["median_ms"])
        assert row["mode"] == ("training" if row["pass"] == "forward+backward" else "inference")
        if row["pass"] == "forward+backward":
            assert row["peak_mb"] >= row["saved_mb"] >= 0
    assert report.machine["torch"] == torch.__version__


def test_training_mode_forward_and_unsupported_sizes_are_reported():
    report = run_benchmark(
        ["bilinear", "mlb"], preset="vqa", batches=[1], passes=["forward"], mode="training",
        min_run_time=0.01, measure_peak=False, progress=False,
    )  # fmt: skip
    assert [row["fusion"] for row in report.results] == ["mlb"]
    assert report.results[0]["mode"] == "training"
    assert "14.7 billion" in report.skipped[0]


def test_case_modes():
    case = Case("mlb", (2, 3), 4, {}, 1, "float32", "forward+backward", "auto", 1)
    assert case.training
    assert not Case("mlb", (2, 3), 4, {}, 1, "float32", "forward", "auto", 1).training


def test_cli_writes_json_csv_and_plots(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    args = ["mlb", "--batch", "1", "2", "--min-run-time", "0.01", "--no-peak", "--no-progress"]
    out = [f"--json={tmp_path / 'r.json'}", f"--csv={tmp_path / 'r.csv'}", f"--plot={tmp_path / 'plots'}"]
    assert main([*args, "--sweep", "mm_dim=8,16", *out]) == 0
    printed = capsys.readouterr().out
    assert "GEMM peak" in printed
    assert "mlb" in printed
    saved = json.loads((tmp_path / "r.json").read_text())
    assert saved["machine"]["cpu"]
    assert len(saved["results"]) == 2 * 2 * 2
    assert {row["sweep_value"] for row in saved["results"]} == {8, 16}
    with open(tmp_path / "r.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 8
    assert rows[0]["machine_torch"] == torch.__version__
    assert (tmp_path / "plots" / "cost_vs_mm_dim.png").stat().st_size > 1000


def test_cli_gemm_peak_and_fraction(capsys):
    assert main(["mlb", "--batch", "4", "--pass", "forward", "--min-run-time", "0.01", "--no-progress"]) == 0
    assert "float32@1t" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["nofusion"], "nofusion"),
        (["mlb", "--preset", "huge"], "unknown preset 'huge'"),
        (["mlb", "--batch", "0"], "argument --batch: must be a whole number of at least 1, got '0'"),
        (["mlb", "--preset", "none"], "--preset none needs --input-dims and --output-dim"),
    ],
)
def test_cli_errors_are_one_line(args, message, capsys):
    assert main([*args, "--no-peak", "--no-progress", "--min-run-time", "0.01"]) == 2
    assert message in capsys.readouterr().err


def test_a_sweep_option_one_fusion_lacks_fails_before_any_case(capsys, monkeypatch):
    ran = []
    monkeypatch.setattr(bench_runner, "run_case", lambda case, **_: ran.append(case) or {})
    args = ["mlb", "mutan", "--sweep", "rank=2,4", "--batch", "1", "--no-peak", "--no-progress"]
    assert main(args) == 2
    assert ran == [], "cases ran before the option was found wrong"
    error = capsys.readouterr().err
    assert "error: mlb with {'mm_dim': 256, 'rank': 2}: MLB: unknown option 'rank'" in error


def test_plot_without_matplotlib_fails_at_the_start(capsys, monkeypatch, tmp_path):
    ran = []
    monkeypatch.setattr(bench_runner, "run_case", lambda case, **_: ran.append(case) or {})
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if not installed
    assert main(["mlb", "--batch", "1", "--no-peak", "--no-progress", f"--plot={tmp_path}"]) == 2
    assert ran == []
    assert "--plot needs matplotlib: pip install 'torch-fusionlib[bench]'" in capsys.readouterr().err


def test_no_peak_says_the_peak_was_not_measured(capsys):
    assert (
        main(
            [
                "mlb",
                "--batch",
                "1",
                "--pass",
                "forward",
                "--min-run-time",
                "0.01",
                "--no-peak",
                "--no-progress",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "measured GEMM peak: not measured (--no-peak)" in printed
    assert "measured GEMM peak: \n" not in printed


def test_a_fusion_whose_inputs_fix_its_output_runs_at_the_presets_with_that_output():
    assert PRESETS["beef"].output_dim_for("film") == 26  # the features it modulates: the first input
    assert PRESETS["beef"].output_dim_for("block") == 7
    report = run_benchmark(
        ["film"], preset="beef", batches=[2], passes=["forward"], compare_naive=True,
        min_run_time=0.01, measure_peak=False, progress=False,
    )  # fmt: skip
    (row,) = report.results
    assert (row["fusion"], row["output_dim"], row["outputs_match"]) == ("film", 26, True)
    assert not report.skipped
