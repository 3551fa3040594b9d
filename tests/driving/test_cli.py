"""Every command on tiny sizes, the torchrun path with two processes, and the errors users see."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from examples.driving.cli.commands import resolve_preset
from examples.driving.cli.parser import build_parser, main
from examples.driving.training.config import get_preset
from examples.driving.training.loop import CHECKPOINT

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "--train-drives",
    "2",
    "--val-drives",
    "1",
    "--test-drives",
    "2",
    "--batch-size",
    "4",
    "--no-progress",
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A BEEF model trained for 3 steps with ``train``; its folder holds the checkpoint."""
    out = tmp_path_factory.mktemp("run")
    cache = tmp_path_factory.mktemp("cache")
    assert main(["train", "--steps", "3", "--out", str(out), "--cache", str(cache), *TINY]) == 0
    return out, cache


def test_demo_trains_evaluates_and_explains(tmp_path, capsys):
    assert main(["--steps", "2", "--explainer-steps", "3", "--out", str(tmp_path), *TINY]) == 0
    printed = capsys.readouterr().out
    assert "mAP" in printed
    assert "driver error" in printed
    assert "annotated:" in printed
    assert "for 3 steps of 64 on its outputs (the same driver, budget and seed)" in printed
    table = printed[printed.index("the paper's claim") :].splitlines()
    assert [line.split("  ")[1] for line in table[3:7]] == [
        "BEEF: BLOCK of the predicted trajectory and layer3",
        "Multi-head: a linear head on the driver's last feature",
        "layer3 alone (an MLP)",
        "chance",
    ]
    results = json.loads((tmp_path / "results.json").read_text())["test"]
    assert 0 <= results["map"] <= 100
    assert results["chance_map"] > 0
    assert sorted(results["side_by_side"]) == ["beef[block]", "layer[layer3]", "multihead"]
    assert results["side_by_side"]["beef[block]"]["map"] == results["map"]  # the main job's model is BEEF's
    assert results["explainer_phase"] == {"steps": 3, "batch_size": 64}
    # The checkpoint holds the explainer fitted after joint training: evaluating it gives the same mAP.
    evaluation = tmp_path / "evaluation"
    assert (
        main(["evaluate", "--checkpoint", str(tmp_path / CHECKPOINT), "--out", str(evaluation), *TINY]) == 0
    )
    evaluated = json.loads((evaluation / "evaluate-test.json").read_text())["test"]
    assert evaluated["map"] == pytest.approx(results["map"], abs=1e-9)
    assert evaluated["map"] != pytest.approx(results["joint_map"], abs=1e-9)


def test_demo_of_the_driver_alone_has_no_explainer_phase(tmp_path, capsys):
    assert main(["--steps", "1", "--method", "driver", "--out", str(tmp_path), *TINY]) == 0
    printed = capsys.readouterr().out
    assert "driver error" in printed
    assert "the paper's claim" not in printed
    assert "side_by_side" not in json.loads((tmp_path / "results.json").read_text())["test"]


def test_train_resumes_and_writes_its_summary(trained, capsys):
    out, cache = trained
    summary = json.loads((out / "train.json").read_text())
    assert summary["config"]["preset"]["training"]["steps"] == 3
    assert "map" in summary["val"]
    assert main(["train", "--steps", "4", "--out", str(out), "--cache", str(cache), *TINY]) == 0
    assert "resuming from" in capsys.readouterr().out


def test_evaluate_a_checkpoint(trained, capsys):
    out, cache = trained
    assert main(["evaluate", "--out", str(out), "--cache", str(cache), *TINY]) == 0
    result = json.loads((out / "evaluate-test.json").read_text())["test"]
    assert result["frames"] == 2 * 360
    assert "crossing pedestrian" in result["ap"]


@pytest.mark.parametrize("gif", [False, True])
def test_explain_draws_a_test_drive(trained, gif, capsys):
    out, cache = trained
    args = ["explain", "--out", str(out), "--cache", str(cache), "--frames", "3", *TINY]
    assert main(args + (["--gif"] if gif else [])) == 0
    picture = out / ("explain-drive0-frame0.gif" if gif else "explain-drive0-frame0.png")
    assert picture.stat().st_size > 1000
    assert capsys.readouterr().out.count("annotated:") == 3


def test_attention_study_on_a_trained_model(trained, capsys):
    out, cache = trained
    args = ["attention", "--out", str(out), "--cache", str(cache), "--seeds", "2", "--explainer-steps", "4"]
    assert main([*args, *TINY]) == 0
    rows = list(csv.DictReader((out / "attention.csv").open()))
    assert [(row["pooling"], row["seed"]) for row in rows] == [
        ("mean", "0"), ("attention", "0"), ("mean", "1"), ("attention", "1"),
    ]  # fmt: skip
    for row in rows:
        assert 0 <= float(row["map"]) <= 100
        if row["pooling"] == "attention":
            assert 0 <= float(row["box_mass"]) <= 100
            assert 0 < float(row["box_share"]) < 100
            assert 0 <= float(row["box_hit"]) <= 100
            assert 0 < float(row["box_chance"]) <= 100
        else:
            assert row["box_mass"] == ""
    tables = (out / "attention.md").read_text()
    assert "| mean | " in tables
    assert "| attention | " in tables
    assert "| all | " in tables
    assert (out / "attention.png").stat().st_size > 1000
    # Another study's table is not replaced without --overwrite.
    capsys.readouterr()
    assert main([*args[:-1], "5", *TINY]) == 2
    assert "attention.json holds" in capsys.readouterr().err


def test_demo_with_attention_fits_both_poolings_and_explain_draws_where_it_looks(tmp_path, capsys):
    demo = ["--pooling", "attention", "--steps", "2", "--explainer-steps", "3", "--out", str(tmp_path), *TINY]
    assert main(demo) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["config"]["model"]["pooling"] == "attention"
    assert list(results["test"]["side_by_side"]) == [
        "beef[block]+attention", "beef[block]", "multihead", "layer[layer3]",
    ]  # fmt: skip
    printed = capsys.readouterr().out
    assert "BLOCK of the predicted trajectory and layer3, attention-pooled" in printed
    assert "BLOCK of the predicted trajectory and layer3   " in printed  # the mean-pooled row as well
    assert main(["explain", "--out", str(tmp_path), "--frames", "2", *TINY]) == 0
    assert (tmp_path / "explain-drive0-frame0.png").stat().st_size > 1000


def test_compare_with_a_frozen_backbone(tmp_path, capsys):
    args = ["compare", "--frozen-backbone", "--fusions", "block", "mlb", "--seeds", "2", "--steps", "2"]
    assert main([*args, "--explainer-steps", "5", "--out", str(tmp_path), *TINY]) == 0
    table = (tmp_path / "compare.md").read_text()
    for method in ("driver", "multihead", "multihead_blinker", "layer[layer3]", "beef[block]", "beef[mlb]"):
        assert f"| {method} |" in table
    rows = (tmp_path / "compare.csv").read_text().splitlines()
    assert len(rows) == 1 + 6 * 2
    assert (tmp_path / "compare.png").stat().st_size > 1000


def test_compare_with_joint_training(tmp_path):
    args = ["compare", "--fusions", "block", "--seeds", "1", "--steps", "1", "--out", str(tmp_path), *TINY]
    assert main(args) == 0
    assert len((tmp_path / "compare.csv").read_text().splitlines()) == 1 + 5


def test_compare_joint_trains_the_headline_rows_as_the_main_job_trains_its_driver(tmp_path):
    steps = ["--steps", "3", "--warmup-steps", "1"]
    args = ["compare", "--joint", "--seeds", "1", *steps, "--out", str(tmp_path / "joint"), *TINY]
    assert main(args) == 0
    with open(tmp_path / "joint" / "compare.csv", newline="") as table:
        rows = {row["method"]: row for row in csv.DictReader(table)}
    assert list(rows) == ["beef[block]", "multihead", "layer[layer3]"]
    assert "the main job's recipe" in (tmp_path / "joint" / "compare.md").read_text()
    # BEEF's row is the main job's joint training of the same seed, scored before its explainer phase.
    demo = ["demo", *steps, "--explainer-steps", "2", "--out", str(tmp_path / "demo"), *TINY]
    assert main(demo) == 0
    results = json.loads((tmp_path / "demo" / "results.json").read_text())
    assert results["config"]["preset"]["name"] == "main"
    assert float(rows["beef[block]"]["map"]) == pytest.approx(results["test"]["joint_map"], abs=1e-9)


def test_layers_study(tmp_path):
    args = ["layers", "--frozen-backbone", "--seeds", "1", "--steps", "1", "--explainer-steps", "3"]
    assert main([*args, "--out", str(tmp_path), *TINY]) == 0
    table = (tmp_path / "layers.md").read_text()
    for layer in ("stem", "layer1", "layer2", "layer3", "layer4"):
        assert f"| {layer} |" in table
    assert (tmp_path / "layers.png").stat().st_size > 1000


def test_missing_study_scores_each_method_at_each_absent_fraction(tmp_path):
    args = [
        "missing",
        "--steps",
        "2",
        "--explainer-steps",
        "4",
        "--seeds",
        "2",
        "--fractions",
        "0",
        "0.5",
        "1",
    ]
    assert main([*args, "--out", str(tmp_path), *TINY]) == 0
    table = (tmp_path / "missing.md").read_text()
    for method in ("zero-filled", "missing_inputs", "missing_inputs + modality dropout"):
        assert f"| {method} |" in table
    rows = list(csv.DictReader((tmp_path / "missing.csv").open()))
    assert len(rows) == 3 * 2 * 3
    by = {(r["method"], r["seed"], float(r["fraction"])): float(r["map"]) for r in rows}
    for seed in ("0", "1"):
        # Nothing absent, or a placeholder that nothing trained (zeros, as the zero-filling): the same
        # explainer (same seed, same batches) gives the same scores.
        for fraction in (0.0, 1.0):
            assert by[("missing_inputs", seed, fraction)] == by[("zero-filled", seed, fraction)]
    assert (tmp_path / "missing.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing", "--fractions", "1.5"], "--fractions must lie in [0, 1], got [1.5]"),
        (["missing", "--modality-dropout", "1"], "--modality-dropout must be in [0, 1), got 1.0"),
        (["--fusion", "blokc"], "blokc"),
        (["--layer", "layer7"], "unknown layer 'layer7'"),
        (["--preset", "huge"], "unknown preset 'huge'"),
        (["--frame-size", "12x12"], "frames of 12x12 pixels"),
        (["--frame-size", "big"], "--frame-size must look like HEIGHTxWIDTH"),
        (["--steps", "0"], "argument --steps: must be at least 1, got 0"),
        (["compare", "--fusions", "nope"], "nope"),
        (["compare", "--joint", "--frozen-backbone"], "leave out --frozen-backbone and --fusions"),
    ],
)
def test_bad_input_is_one_clear_line(args, message, capsys, tmp_path):
    assert main([*args, "--out", str(tmp_path), *TINY]) == 2
    error = capsys.readouterr().err
    assert error.startswith("error: ")
    assert message in error
    assert "Traceback" not in error


def test_the_stem_pool_is_the_presets_unless_the_command_line_says_otherwise():
    parser = build_parser()
    assert resolve_preset(parser.parse_args(["demo"]), default_preset="main").backbone.stem_pool
    assert not resolve_preset(parser.parse_args(["demo"])).backbone.stem_pool  # tiny
    main_without = resolve_preset(parser.parse_args(["demo", "--no-stem-pool"]), default_preset="main")
    assert main_without.backbone == dataclasses.replace(get_preset("main").backbone, stem_pool=False)
    assert resolve_preset(parser.parse_args(["demo", "--stem-pool"])).backbone.stem_pool
    tiny = get_preset("tiny")  # as a checkpoint of it was trained: without the pool
    assert resolve_preset(parser.parse_args(["evaluate", "--no-stem-pool"]), trained=tiny) == tiny
    with pytest.raises(
        ValueError, match=r"--stem-pool cannot change a trained model's network \(trained without it\)"
    ):
        resolve_preset(parser.parse_args(["evaluate", "--stem-pool"]), trained=tiny)


def test_a_corrupt_or_mismatched_checkpoint_is_one_clear_line(tmp_path, trained, capsys):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"\x00" * 100)
    assert main(["evaluate", "--checkpoint", str(broken), *TINY]) == 2
    assert "is corrupt or not a checkpoint" in capsys.readouterr().err
    out, _ = trained
    assert main(["evaluate", "--out", str(out), "--preset", "paper", *TINY]) == 2
    assert "trained with preset 'tiny', not 'paper'" in capsys.readouterr().err


def test_torchrun_trains_on_two_processes(tmp_path):
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
        "-m", "examples.driving", "train", "--steps", "2", "--out", str(tmp_path / "run"),
        "--cache", str(tmp_path / "cache"), *TINY,
    ]  # fmt: skip
    environment = {**os.environ, "PYTHONPATH": str(ROOT)}
    finished = subprocess.run(command, cwd=ROOT, env=environment, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr[-3000:]
    # Only the main process logs and writes.
    assert finished.stdout.count("train: 2 drives") == 1
    assert (tmp_path / "run" / CHECKPOINT).exists()
    summary = json.loads((tmp_path / "run" / "train.json").read_text())
    assert summary["processes"] == 2


def test_the_main_job_warms_up_and_decays_its_rate_and_the_other_commands_keep_the_preset():
    from examples.driving.cli.commands import resolve_preset
    from examples.driving.cli.parser import build_parser
    from examples.driving.studies.main_job import MAIN_JOB_SCHEDULE

    parser = build_parser()
    demo = resolve_preset(parser.parse_args(["demo"]), defaults=MAIN_JOB_SCHEDULE)
    assert (demo.training.warmup_steps, demo.training.schedule) == (50, "cosine")
    train = resolve_preset(parser.parse_args(["train"]))
    assert (train.training.warmup_steps, train.training.schedule) == (0, "constant")
    chosen = resolve_preset(
        parser.parse_args(["demo", "--schedule", "constant", "--warmup-steps", "0"]),
        defaults=MAIN_JOB_SCHEDULE,
    )
    assert (chosen.training.warmup_steps, chosen.training.schedule) == (0, "constant")
    assert resolve_preset(parser.parse_args(["train", "--schedule", "cosine"])).training.schedule == "cosine"
