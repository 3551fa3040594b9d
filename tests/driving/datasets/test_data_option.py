"""``--data hdd`` and ``--data bddx`` select the loaders in the commands; the wrong pairing is an error."""

from __future__ import annotations

import json

import pytest

from examples.driving.cli.parser import main

from ...conftest import import_extra
from .fixtures import write_bddx, write_hdd


@pytest.fixture(autouse=True)
def _examples_extra():
    for module in ("tqdm", "sklearn", "matplotlib"):
        import_extra(module, "examples")


# One event of each cause, each around one 3 Hz frame (frames 6, 16, ..., 106 of the 30 fps video).
ALL_CAUSES = [(1, 16, 150.0, 400.0), (1, 17, 500.0, 700.0), (1, 18, 1000.0, 2500.0), (1, 19, 2510.0, 2600.0),
              (1, 20, 2800.0, 2900.0), (1, 21, 3000.0, 3600.0), (1, 22, 3100.0, 3300.0)]  # fmt: skip


def test_train_and_evaluate_on_hdd(tmp_path):
    root = write_hdd(tmp_path / "hdd", events=ALL_CAUSES)
    out = tmp_path / "run"
    common = [
        "--data",
        "hdd",
        "--data-dir",
        str(root),
        "--out",
        str(out),
        "--no-progress",
        "--batch-size",
        "2",
    ]
    assert main(["train", "--steps", "2", *common]) == 0
    assert main(["evaluate", *common]) == 0
    result = json.loads((out / "evaluate-test.json").read_text())
    assert result["test"]["frames"] == 11  # the fixture's 3 Hz frames


def test_caption_train_on_bddx(tmp_path):
    import_extra("pycocoevalcap", "captions")
    root = write_bddx(tmp_path / "bddx")
    out = tmp_path / "captions"
    arguments = ["caption", "train", "--data", "bddx", "--data-dir", str(root), "--out", str(out),
                 "--driver-steps", "2", "--caption-steps", "3", "--no-meteor", "--samples", "1", "--no-progress"]  # fmt: skip
    assert main(arguments) == 0
    results = json.loads((out / "caption-train.json").read_text())
    assert results["segments"] == {"train": 1, "val": 1, "test": 1}
    assert results["samples"][0]["human"] == "The car slows down because the light is red"
    # The dataset moved: --data-dir overrides the folder the checkpoint recorded.
    moved = root.rename(tmp_path / "bddx-moved")
    evaluate = ["caption", "evaluate", "--out", str(out), "--no-meteor", "--no-progress"]
    assert main([*evaluate, "--data-dir", str(moved)]) == 0
    scores = json.loads((out / "caption-evaluate-test.json").read_text())["scores"]
    assert scores == pytest.approx(results["test"])
    assert main(evaluate) == 2  # the recorded folder is gone


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["train", "--data", "bddx", "--data-dir", "x"], "BDD-X has no cause annotations"),
        (["train", "--data", "hdd"], "--data hdd needs --data-dir"),
        (["caption", "train", "--data", "hdd", "--data-dir", "x", "--no-meteor"], "HDD has no captions"),
        (["caption", "train", "--data", "bddx", "--no-meteor"], "--data bddx needs --data-dir"),
        (
            ["train", "--data", "hdd", "--data-dir", "/nonexistent/hdd", "--steps", "1"],
            "saved_index.pkl: annotation index not found",
        ),
    ],
)
def test_wrong_data_options_are_one_error_line(tmp_path, capsys, arguments, message):
    assert main([*arguments, "--out", str(tmp_path), "--no-progress"]) == 2
    assert message in capsys.readouterr().err
