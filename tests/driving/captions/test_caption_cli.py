"""``python -m examples.driving caption ...`` on tiny sizes: every command, and the errors users see."""

from __future__ import annotations

import csv
import json
import math

import pytest

from examples.driving.captions import metrics
from examples.driving.cli.parser import main

from ...conftest import import_extra

TINY = [
    "--driver-steps", "3", "--caption-steps", "6", "--train-drives", "2", "--val-drives", "1",
    "--test-drives", "1", "--samples", "2", "--no-progress",
]  # fmt: skip


@pytest.fixture(autouse=True)
def _captions_extra():
    import_extra("pycocoevalcap", "captions")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out, cache = tmp_path_factory.mktemp("captions"), tmp_path_factory.mktemp("cache")
    import_extra("pycocoevalcap", "captions")
    assert main(["caption", "train", "--no-meteor", "--out", str(out), "--cache", str(cache), *TINY]) == 0
    return out, cache


def test_train_writes_a_checkpoint_scores_and_samples(trained):
    out, _ = trained
    assert (out / "caption.pt").is_file()
    results = json.loads((out / "caption-train.json").read_text())
    assert results["config"] == "beef[block]"
    parts = {"grammatical", "reason", "color", "side"}  # the synthetic world's justifications read back
    assert set(results["test"]) == {"bleu4", "cider", "course_mae", "acceleration_mae", *parts}
    assert all(math.isnan(results["test"][part]) or 0 <= results["test"][part] <= 100 for part in parts)
    assert results["segments"]["train"] > 10
    assert len(results["samples"]) == 2
    assert set(results["samples"][0]) >= {"human", "T=0", "T=0.3 (a)"}


def test_evaluate_reproduces_the_scores_of_train(trained, capsys):
    out, cache = trained
    assert (
        main(
            ["caption", "evaluate", "--no-meteor", "--out", str(out), "--cache", str(cache), "--no-progress"]
        )
        == 0
    )
    scores = json.loads((out / "caption-evaluate-test.json").read_text())["scores"]
    trained_scores = json.loads((out / "caption-train.json").read_text())["test"]
    assert scores == pytest.approx(trained_scores, nan_ok=True)
    assert "BLEU-4" in capsys.readouterr().out


def test_evaluate_with_meteor(trained, java):
    out, cache = trained
    assert main(["caption", "evaluate", "--out", str(out), "--cache", str(cache), "--no-progress"]) == 0
    scores = json.loads((out / "caption-evaluate-test.json").read_text())["scores"]
    assert 0 <= scores["meteor"] <= 100


def test_samples_print_the_human_reference_beside_both_temperatures(trained, capsys):
    out, cache = trained
    assert (
        main(
            [
                "caption",
                "samples",
                "--out",
                str(out),
                "--cache",
                str(cache),
                "--samples",
                "3",
                "--no-progress",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert printed.count("human") == 3
    assert printed.count("T=0.3 (b)") == 3
    assert len(json.loads((out / "caption-samples.json").read_text())["samples"]) == 3


def test_compare_writes_the_three_rows(tmp_path, trained):
    _, cache = trained
    assert (
        main(
            [
                "caption",
                "compare",
                "--seeds",
                "1",
                "--no-meteor",
                "--out",
                str(tmp_path),
                "--cache",
                str(cache),
                *TINY,
            ]
        )
        == 0
    )
    table = (tmp_path / "caption-compare.md").read_text()
    for label in ("beef[block]", "layer2", "decision"):
        assert f"| {label} |" in table
    with open(tmp_path / "caption-compare.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["model"] for row in rows] == ["beef[block]", "layer2", "decision"]
    assert {"bleu4_mean", "bleu4_std", "cider_mean"} <= set(rows[0])


def test_errors_are_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    assert main(["caption", "evaluate", "--checkpoint", str(tmp_path / "none.pt"), "--no-meteor"]) == 2
    assert "error: checkpoint" in capsys.readouterr().err
    assert main(["caption", "train", "--fusion", "blok", "--out", str(tmp_path), *TINY, "--no-meteor"]) == 2
    assert "unknown fusion 'blok'" in capsys.readouterr().err
    assert main(["caption", "train", "--driver-steps", "0", "--out", str(tmp_path), "--no-meteor"]) == 2
    assert "argument --driver-steps: must be at least 1, got 0" in capsys.readouterr().err
    monkeypatch.setattr(metrics.shutil, "which", lambda name: None)
    assert main(["caption", "train", "--out", str(tmp_path), *TINY]) == 2
    assert "METEOR needs Java" in capsys.readouterr().err
    assert main(["caption", "train", "--method", "words"]) == 2
    assert "error: argument --method: invalid choice: 'words'" in capsys.readouterr().err
