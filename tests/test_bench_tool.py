"""The benchmark tool as a user meets it: options per fusion, sweeps, plots, --help and its JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

import fusionlib as fl
import fusionlib.bench.cli as cli
from fusionlib.bench import Report, run_benchmark
from fusionlib.bench.cli import main

from .conftest import import_extra

QUICK = ["--batch", "1", "--min-run-time", "0.01", "--no-progress"]


def test_an_option_for_one_fusion_reaches_that_fusion_only():
    report = run_benchmark(
        ["block", "mutan"], preset="beef", batches=[1], passes=["forward"], hyperparameters={"block.chunks": 4},
        min_run_time=0.01, measure_peak=False, progress=False,
    )  # fmt: skip
    by_fusion = {row["fusion"]: row["hyperparameters"] for row in report.results}
    assert by_fusion["block"] == {"mm_dim": 256, "chunks": 4, "rank": 5, "pos_norm": "after_cat"}
    assert by_fusion["mutan"] == {"mm_dim": 256, "rank": 5}
    assert by_fusion["block"]["chunks"] == 4


def test_an_option_for_a_fusion_not_measured_is_refused(capsys):
    assert main(["mutan", "--set", "block.chunks=4", "--no-peak", *QUICK]) == 2
    assert "block.chunks: 'block' is not among the fusions measured (mutan)" in capsys.readouterr().err


def test_the_sweep_table_names_the_swept_value_and_the_peak_is_measured_once(monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(cli, "gemm_peak", lambda dtype, threads: calls.append((dtype, threads)) or 100.0)
    import fusionlib.bench as bench

    monkeypatch.setattr(bench, "gemm_peak", lambda dtype, threads: calls.append((dtype, threads)) or 100.0)
    assert main(["mlb", "--sweep", "mm_dim=8,16,32", "--pass", "forward", *QUICK]) == 0
    assert calls == [(torch.float32, 1)]  # three values, one measurement
    header, _, *rows = capsys.readouterr().out.splitlines()[2:]
    assert header.split()[:2] == ["fusion", "mm_dim"]
    assert [row.split()[1] for row in rows] == ["8", "16", "32"]


def test_the_json_carries_the_version_the_run_and_hyperparameters_as_objects(tmp_path):
    path = tmp_path / "run.json"
    assert (
        main(["block", "--set", "block.rank=3", "--pass", "forward", "--no-peak", f"--json={path}", *QUICK])
        == 0
    )
    saved = json.loads(path.read_text())
    assert saved["fusionlib"] == fl.__version__
    assert saved["run"]["fusions"] == ["block"]
    assert saved["run"]["hyperparameters"] == {"block.rank": 3}
    assert saved["run"]["passes"] == ["forward"]
    assert saved["results"][0]["hyperparameters"] == {
        "mm_dim": 256,
        "chunks": 5,
        "rank": 3,
        "pos_norm": "after_cat",
    }
    assert Report.read_json(path).run == saved["run"]


def test_backward_is_the_former_name_of_forward_and_backward():
    report = run_benchmark(
        ["mlb"], preset="beef", batches=[1], passes=["backward"], min_run_time=0.01, measure_peak=False,
        progress=False,
    )  # fmt: skip
    assert report.results[0]["pass"] == "forward+backward"
    assert report.results[0]["mode"] == "training"


def test_help_names_the_program_as_it_was_started_and_shows_defaults():
    module = subprocess.run(
        [sys.executable, "-m", "fusionlib.bench", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert module.startswith("usage: python -m fusionlib.bench")
    assert "``" not in module  # no raw reStructuredText
    assert "(default: [1, 16, 256])" in module
    assert "forward+backward" in module
    version = subprocess.run(
        [sys.executable, "-m", "fusionlib.bench", "--version"], capture_output=True, text=True, check=True
    ).stdout
    assert version.startswith(f"python -m fusionlib.bench {fl.__version__}")


def test_the_program_name_of_the_installed_script(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/usr/local/bin/fusionlib-bench", "--help"])
    assert cli.build_parser().prog == "fusionlib-bench"


def test_plots_show_every_dtype_thread_count_and_the_plain_curves(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from fusionlib.bench import plots

    kept = []
    monkeypatch.setattr(plt, "close", kept.append)
    report = run_benchmark(
        ["mlb"], preset="beef", batches=[1, 2], dtypes=["float32", "float64"], threads=[1, 2],
        passes=["forward+backward", "forward"], compare_naive=True, min_run_time=0.01, measure_peak=False,
        progress=False,
    )  # fmt: skip
    plots.plot_report(report, tmp_path)
    (figure,) = kept
    forward, both = figure.axes
    assert (forward.get_title(), both.get_title()) == ("forward", "forward+backward")
    labels = set(forward.get_legend_handles_labels()[1])
    assert labels == {
        f"mlb {dtype} {threads}t{plain}"
        for dtype in ("float32", "float64")
        for threads in (1, 2)
        for plain in ("", " (plain)")
    }


def test_the_sweep_plot_has_a_legend_for_the_parameters(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    kept = []
    monkeypatch.setattr(plt, "close", kept.append)
    assert (
        main(
            [
                "mlb",
                "mutan",
                "--sweep",
                "mm_dim=8,16",
                "--pass",
                "forward",
                "--no-peak",
                f"--plot={tmp_path}",
                *QUICK,
            ]
        )
        == 0
    )
    sweep_figure = kept[-1]
    _, size = sweep_figure.axes
    assert [text.get_text() for text in size.get_legend().get_texts()] == ["mlb", "mutan"]
    assert [list(line.get_xdata()) for line in size.get_lines()] == [[8, 16], [8, 16]]


# --------------------------------------------- every bad option refused before measuring, not after it
@pytest.fixture
def nothing_measured(monkeypatch):
    """Fails the test if a case is measured: the checks must come first."""

    def refuse(*args, **kwargs):
        raise AssertionError("a case was measured before the options were checked")

    monkeypatch.setattr(cli, "run_benchmark", refuse)


@pytest.mark.parametrize("seconds", ["nan", "inf", "-1", "0", "soon"])
def test_a_min_run_time_that_is_not_a_positive_finite_number_is_refused(seconds, capsys, nothing_measured):
    # nan and inf hung with no output; -1 was accepted.
    assert main(["mlb", "--min-run-time", seconds, "--no-peak"]) == 2
    assert "--min-run-time" in capsys.readouterr().err


def test_an_empty_sweep_is_refused(capsys, nothing_measured):
    assert main(["mlb", "--sweep", "mm_dim=[]", *QUICK]) == 2
    assert "--sweep mm_dim needs at least one value" in capsys.readouterr().err


def test_a_plot_of_a_sweep_of_lists_is_refused_before_measuring(tmp_path, capsys, nothing_measured):
    import_extra("matplotlib", "bench")  # without it, --plot is refused for that first
    args = ["cat_mlp", "--sweep", "dimensions=[[4],[8]]", f"--plot={tmp_path / 'plots'}", "--no-peak", *QUICK]
    assert main(args) == 2
    assert "--plot draws cost against --sweep dimensions, which needs numbers" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flag", "make", "message"),
    [
        ("--json", lambda p: p.mkdir(), "is a folder; give a file name"),
        ("--csv", lambda p: p.mkdir(), "is a folder; give a file name"),
        ("--json", lambda p: p.write_text("{}"), "exists (another run's results?); choose another name or pass --overwrite"),
        ("--plot", lambda p: p.write_text(""), "is a file; --plot takes a folder"),
        ("--plot", lambda p: (p.mkdir(), (p / "latency_vs_batch.png").write_bytes(b"x")), "holds latency_vs_batch.png already"),
    ],
)  # fmt: skip
def test_an_output_path_that_cannot_take_the_results_is_refused_before_measuring(
    tmp_path, capsys, nothing_measured, flag, make, message
):
    if flag == "--plot":
        import_extra("matplotlib", "bench")  # without it, --plot is refused for that first
    path = tmp_path / "out"
    make(path)
    assert main(["mlb", f"{flag}={path}", "--no-peak", *QUICK]) == 2
    assert message in capsys.readouterr().err


def test_results_go_into_a_missing_folder_and_replace_a_file_only_with_overwrite(tmp_path):
    path = tmp_path / "new" / "folder" / "run.json"
    args = ["mlb", "--pass", "forward", "--no-peak", f"--json={path}", *QUICK]
    assert main(args) == 0
    first = json.loads(path.read_text())
    assert main(args) == 2
    assert json.loads(path.read_text()) == first
    assert main([*args, "--overwrite"]) == 0


def test_an_import_that_exits_is_named(tmp_path, monkeypatch, capsys):
    (tmp_path / "exits_on_import.py").write_text("import sys\nsys.exit(3)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert main(["--import", "exits_on_import", "mlb", "--no-peak", *QUICK]) == 2
    assert "--import exits_on_import: SystemExit: 3" in capsys.readouterr().err


def test_a_fusion_whose_output_has_the_wrong_shape_is_refused(capsys):
    class Halved(fl.MLB):
        def forward(self, *inputs, **kwargs):
            return super().forward(*inputs, **kwargs)[..., :1]

    fl.register("halved_for_test")(Halved)
    try:
        assert main(["halved_for_test", "--pass", "forward", "--no-peak", *QUICK]) == 2
    finally:
        fl.unregister("halved_for_test")
    error = capsys.readouterr().err
    assert (
        "halved_for_test: a batch of 2 must give an output of shape (2, 7) ((batch, output_dim)), got (2, 1)"
        in error
    )


def test_the_figures_are_titled_read_as_numbers_draw_the_iqr_and_use_canonical_names(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from fusionlib.bench import plots

    kept = []
    monkeypatch.setattr(plt, "close", kept.append)
    sweep = run_benchmark(
        ["concat_mlp", "Block"], preset="beef", batches=[1, 4], passes=["forward"], compare_naive=True,
        min_run_time=0.01, measure_peak=False, progress=False,
    )  # fmt: skip
    assert [row["fusion"] for row in sweep.results] == ["cat_mlp", "cat_mlp", "block", "block"]
    plots.plot_report(sweep, tmp_path)
    (figure,) = kept
    title = figure._suptitle.get_text()
    assert "preset beef" in title
    assert "float32" in title
    assert "1 thread" in title
    (axis,) = figure.axes
    figure.canvas.draw()
    ticks = [label.get_text() for label in axis.get_yticklabels() if label.get_text()]
    assert ticks
    assert all("10^" not in tick and "$" not in tick for tick in ticks), ticks
    # Each series draws its IQR: an errorbar container whose bars have the IQR's length.
    containers = [c for c in axis.containers if c.get_label() == "block"]
    (bars,) = containers[0].lines[2]
    segments = bars.get_segments()
    block = [row for row in sweep.results if row["fusion"] == "block"]
    lengths = sorted(float(segment[1][1] - segment[0][1]) for segment in segments)
    assert lengths == pytest.approx(sorted(row["iqr_ms"] for row in block))

    kept.clear()
    one = run_benchmark(
        ["mlb", "block"], preset="beef", batches=[4], passes=["forward"], compare_naive=True,
        min_run_time=0.01, measure_peak=False, progress=False,
    )  # fmt: skip
    plots.plot_report(one, tmp_path / "one")
    (figure,) = kept
    (axis,) = figure.axes
    assert axis.get_title() == "forward, batch 4"
    names = [label.get_text() for label in axis.get_yticklabels()]
    assert sorted(names) == ["block", "block (plain)", "mlb", "mlb (plain)"]
    assert len(axis.patches) == 4  # a bar each, not a column of dots
