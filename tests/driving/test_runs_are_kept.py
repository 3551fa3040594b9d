"""Users' runs are never destroyed, training stops on a non-finite loss, and every option is checked
where it is parsed, the error naming it."""

from __future__ import annotations

import json

import pytest
import torch

from examples.driving.cli.parser import main
from examples.driving.training.checkpoint import load_checkpoint, save_checkpoint
from examples.driving.training.loop import CHECKPOINT

from .test_cli import TINY


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture
def three_step_run(tmp_path, cache):
    out = tmp_path / "run"
    assert main(["train", "--steps", "3", "--out", str(out), "--cache", str(cache), *TINY]) == 0
    return out


def _step_and_fusion(out):
    config, contents = load_checkpoint(out / CHECKPOINT)
    return int(contents["step"]), config["model"]["fusion"]


def test_demo_refuses_to_replace_a_different_run(three_step_run, cache, capsys):
    capsys.readouterr()
    before = (three_step_run / CHECKPOINT).read_bytes()
    args = [
        "demo",
        "--steps",
        "1",
        "--explainer-steps",
        "2",
        "--fusion",
        "mlb",
        "--out",
        str(three_step_run),
        "--cache",
        str(cache),
        *TINY,
    ]
    assert main(args) == 2
    error = capsys.readouterr().err
    assert "holds another run's checkpoint (step 3)" in error
    assert "model.fusion: 'block' -> 'mlb'" in error
    assert "choose another --out" in error.lower()
    assert "--overwrite" in error
    assert (three_step_run / CHECKPOINT).read_bytes() == before
    assert main([*args, "--overwrite"]) == 0  # asked for on purpose
    assert _step_and_fusion(three_step_run) == (1, "mlb")


def test_demo_may_rerun_the_same_run(tmp_path, cache):
    args = [
        "demo",
        "--steps",
        "1",
        "--explainer-steps",
        "2",
        "--out",
        str(tmp_path),
        "--cache",
        str(cache),
        *TINY,
    ]
    assert main(args) == 0
    first = json.loads((tmp_path / "results.json").read_text())["test"]
    assert main(args) == 0  # the same configuration: the same deterministic result, nothing lost
    assert json.loads((tmp_path / "results.json").read_text())["test"]["map"] == pytest.approx(first["map"])


def test_train_refuses_fewer_steps_than_the_checkpoint_has(three_step_run, cache, capsys):
    capsys.readouterr()
    summary_before = (three_step_run / "train.json").read_text()
    assert main(["train", "--steps", "1", "--out", str(three_step_run), "--cache", str(cache), *TINY]) == 2
    assert "is at step 3, past --steps 1" in capsys.readouterr().err
    assert _step_and_fusion(three_step_run) == (3, "block")
    assert (three_step_run / "train.json").read_text() == summary_before  # the records still agree


def test_evaluate_refuses_to_write_into_another_runs_folder(three_step_run, tmp_path, cache, capsys):
    other = tmp_path / "other"
    assert (
        main(["train", "--steps", "1", "--fusion", "mlb", "--out", str(other), "--cache", str(cache), *TINY])
        == 0
    )
    capsys.readouterr()
    args = [
        "evaluate",
        "--checkpoint",
        str(other / CHECKPOINT),
        "--out",
        str(three_step_run),
        "--cache",
        str(cache),
    ]
    assert main([*args, *TINY]) == 2
    assert "holds another run's checkpoint (step 3)" in capsys.readouterr().err
    assert not (three_step_run / "evaluate-test.json").exists()


def test_a_study_refuses_to_replace_another_studys_tables(tmp_path, cache, capsys):
    args = ["compare", "--fusions", "mlb", "--seeds", "1", "--steps", "1", "--frozen-backbone"]
    common = ["--explainer-steps", "2", "--out", str(tmp_path), "--cache", str(cache), *TINY]
    assert main([*args, *common]) == 0
    table = (tmp_path / "compare.md").read_text()
    capsys.readouterr()
    assert main([*args[:2], "block", *args[3:], *common]) == 2
    assert (
        "compare.json holds another run's results (fusions: ['mlb'] -> ['block'])" in capsys.readouterr().err
    )
    assert (tmp_path / "compare.md").read_text() == table


@pytest.mark.parametrize("lr", ["inf", "nan", "0", "-1e-3"])
def test_a_non_finite_or_non_positive_learning_rate_is_refused(lr, tmp_path, capsys):
    assert main(["train", f"--lr={lr}", "--out", str(tmp_path), *TINY]) == 2
    assert f"argument --lr: must be a finite number above 0, got {lr}" in capsys.readouterr().err
    assert not (tmp_path / CHECKPOINT).exists()


def test_a_non_finite_loss_stops_training_and_keeps_the_good_checkpoint(
    three_step_run, cache, capsys, monkeypatch
):
    capsys.readouterr()
    before = (three_step_run / CHECKPOINT).read_bytes()
    import examples.driving.training.loop as training

    monkeypatch.setattr(
        training, "trajectory_loss", lambda *_: torch.tensor(float("nan"), requires_grad=True)
    )
    assert main(["train", "--steps", "5", "--out", str(three_step_run), "--cache", str(cache), *TINY]) == 2
    error = capsys.readouterr().err
    assert "step 4: the loss became non-finite (driving nan" in error
    assert f"{three_step_run / CHECKPOINT} still holds step 3" in error
    assert (three_step_run / CHECKPOINT).read_bytes() == before


def test_parameters_that_became_non_finite_are_not_saved(tmp_path, cache, capsys, monkeypatch):
    import examples.driving.training.loop as training

    class Exploding(torch.optim.Adam):
        def step(self, closure=None):
            for group in self.param_groups:
                for parameter in group["params"]:
                    parameter.data.fill_(float("inf"))

    monkeypatch.setattr(training.torch.optim, "Adam", Exploding)
    assert main(["train", "--steps", "1", "--out", str(tmp_path), "--cache", str(cache), *TINY]) == 2
    assert "step 1: the model's parameters became non-finite; not saved" in capsys.readouterr().err
    assert not (tmp_path / CHECKPOINT).exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--threads", "0"], "argument --threads: must be at least 1, got 0"),
        (["train", "--checkpoint-every", "0"], "argument --checkpoint-every: must be at least 1, got 0"),
        (["train", "--seed", "-1"], "argument --seed: must be at least 0, got -1"),
        (["train", "--drive-seconds", "nan"], "argument --drive-seconds: must be a finite number above 0, got nan"),
        (["train", "--batch-size", "two"], "argument --batch-size: expected an integer, got 'two'"),
        (["explain", "--stride", "0"], "argument --stride: must be at least 1, got 0"),
        (["explain", "--frames", "0"], "argument --frames: must be at least 1, got 0"),
        (["caption", "train", "--caption-lr", "inf"], "argument --caption-lr: must be a finite number above 0, got inf"),
        (["train", "--explanation-weight", "-1"], "argument --explanation-weight: must be a finite number of at least 0, got -1"),
        (["demo", "--explanation-weight", "inf"], "argument --explanation-weight: must be a finite number of at least 0, got inf"),
        (["train", "--balanced-share", "1.5"], "argument --balanced-share: must lie in [0, 1], got 1.5"),
        (["demo", "--balanced-share", "nan"], "argument --balanced-share: must lie in [0, 1], got nan"),
        (["demo", "--balanced-share", "half"], "argument --balanced-share: expected a number, got 'half'"),
    ],
)  # fmt: skip
def test_every_option_is_validated_where_it_is_parsed(args, message, tmp_path, capsys):
    assert main([*args, "--out", str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert message in error
    assert "Traceback" not in error
    assert not any(tmp_path.iterdir())


def test_a_checkpoint_saved_with_the_flat_preset_loads_as_the_same_run(three_step_run):
    from examples.driving.training.loop import current_layout, load_model, without_steps

    config, contents = load_checkpoint(three_step_run / CHECKPOINT)
    preset = config["preset"]
    flat = {"name": preset["name"], "backbone": preset["backbone"]}
    for concern in ("world", "training", "evaluation"):
        flat.update(preset[concern])  # the layout of checkpoints saved before the preset's split
    # They also predate the balanced batches and the weighted explanation loss: uniform draws, weight 1.
    assert (flat.pop("balanced_share"), flat.pop("explanation_weight")) == (0.0, 1.0)
    # And the explainer's pooling: by mean.
    model_settings = dict(config["model"])
    assert model_settings.pop("pooling") == "mean"
    old = three_step_run / "old" / CHECKPOINT
    old.parent.mkdir()
    state = {key: value for key, value in contents.items() if key not in ("format", "config", "step")}
    old_config = {**config, "preset": flat, "model": model_settings}
    save_checkpoint(old, config=old_config, step=int(contents["step"]), state=state)
    run, model = load_model(old)
    assert run.to_dict() == config
    assert current_layout(load_checkpoint(old)[0]) == config
    assert without_steps(load_checkpoint(old)[0]) == without_steps(config)
    _, current = load_model(three_step_run / CHECKPOINT)
    for name, value in current.state_dict().items():
        assert torch.equal(model.state_dict()[name], value), name
    added = ("balanced_share", "explanation_weight")
    nested = {**preset, "training": {k: v for k, v in preset["training"].items() if k not in added}}
    assert without_steps({**config, "preset": nested}) == without_steps(config)


def test_a_wrong_typed_checkpoint_field_is_named(three_step_run, capsys):
    config, contents = load_checkpoint(three_step_run / CHECKPOINT)
    config["preset"]["world"]["height"] = "36"
    broken = three_step_run / "broken.pt"
    state = {key: value for key, value in contents.items() if key not in ("format", "config", "step")}
    save_checkpoint(broken, config=config, step=int(contents["step"]), state=state)
    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", str(broken), "--out", str(three_step_run), *TINY]) == 2
    error = capsys.readouterr().err
    assert "config field preset.world.height must be int, got '36' (str)" in error
    assert "Traceback" not in error


def test_caption_commands_refuse_another_runs_folder(tmp_path, capsys):
    from examples.driving.cli.parser import build_parser
    from examples.driving.training.run_folder import run_identity

    command = ["caption", "train", "--no-meteor", "--out", str(tmp_path)]
    earlier = run_identity(build_parser().parse_args([*command, "--method", "decision"]))
    (tmp_path / "caption-train.json").write_text(json.dumps({"run": earlier, "test": {}}))
    assert main(command) == 2
    assert (
        "caption-train.json holds another run's results (method: 'decision' -> 'beef')"
        in capsys.readouterr().err
    )
    other = tmp_path / "unrecorded"
    other.mkdir()
    (other / "caption.pt").write_bytes(b"a model of a run that left no record")
    assert main(["caption", "train", "--no-meteor", "--out", str(other)]) == 2
    assert "holds a caption model whose run left no caption-train.json" in capsys.readouterr().err


def _train(out, cache, *extra):
    return main(["train", "--steps", "3", "--out", str(out), "--cache", str(cache), *TINY, *extra])


def test_no_resume_does_not_replace_another_runs_checkpoint(three_step_run, cache, capsys):
    capsys.readouterr()
    before = {name: (three_step_run / name).read_bytes() for name in (CHECKPOINT, "train.json")}
    assert _train(three_step_run, cache, "--fusion", "mlb") == 2
    error = capsys.readouterr().err
    assert "holds another run's checkpoint" in error
    assert "--overwrite" in error
    assert "--no-resume" not in error  # it would have replaced the run
    assert _train(three_step_run, cache, "--fusion", "mlb", "--no-resume") == 2
    assert "holds another run's checkpoint" in capsys.readouterr().err
    assert {name: (three_step_run / name).read_bytes() for name in before} == before
    assert _train(three_step_run, cache, "--no-resume") == 0  # the same run, started over on purpose
    assert _train(three_step_run, cache, "--fusion", "mlb", "--overwrite") == 0
    assert _step_and_fusion(three_step_run) == (3, "mlb")


def test_a_second_command_into_a_locked_folder_is_refused(tmp_path, cache, capsys):
    from examples.driving.training.files import run_lock

    out = tmp_path / "run"
    with run_lock(out):  # another run is writing there (its lock is the operating system's)
        assert _train(out, cache) == 2
        assert "is writing to" in capsys.readouterr().err
        assert not (out / CHECKPOINT).exists()
    assert _train(out, cache) == 0  # released when that run ends, or dies


def test_two_runs_started_at_once_into_one_folder_do_not_both_succeed(tmp_path, cache):
    import subprocess
    import sys

    out = tmp_path / "run"
    command = [sys.executable, "-m", "examples.driving", "train", "--steps", "3", "--out", str(out)]
    command += ["--cache", str(cache), "--no-progress", *TINY]
    runs = [
        subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)
    ]
    results = [(run.wait(timeout=600), run.stderr.read()) for run in runs]
    # Both started together (each takes seconds to train): one trains, the other is refused at once.
    # Without a lock both exited 0, each reporting the checkpoint, one run's results gone.
    assert sorted(code for code, _ in results) == [0, 2], results
    refused = next(error for code, error in results if code == 2)
    assert "is writing to" in refused, refused
    assert _step_and_fusion(out) == (3, "block")


def test_a_planted_temporary_link_is_never_followed(three_step_run, cache, tmp_path):
    victim = tmp_path / "victim.bin"
    victim.write_bytes(b"precious")
    for name in ("checkpoint.pt.tmp", ".checkpoint.pt.tmp", "train.json.tmp"):
        (three_step_run / name).symlink_to(victim)
    assert _train(three_step_run, cache, "--no-resume") == 0
    assert victim.read_bytes() == b"precious"
    assert not [p for p in three_step_run.iterdir() if p.name.endswith(".tmp") and not p.is_symlink()]


def test_an_out_that_is_a_file_is_named(tmp_path, cache, capsys):
    out = tmp_path / "results"
    out.write_text("not a folder")
    assert _train(out, cache) == 2
    assert f"--out {out} is a file, not a folder" in capsys.readouterr().err
    assert out.read_text() == "not a folder"


def test_a_checkpoint_that_is_a_folder_is_named_before_training(tmp_path, cache, capsys, monkeypatch):
    import examples.driving.cli.commands as commands

    out = tmp_path / "run"
    (out / CHECKPOINT).mkdir(parents=True)
    (out / CHECKPOINT / "kept.txt").write_text("a folder of the user's")
    trained = []
    monkeypatch.setattr(commands, "train", lambda *args, **kwargs: trained.append(1))
    for extra in ((), ("--overwrite",)):
        assert _train(out, cache, *extra) == 2
        error = capsys.readouterr().err
        assert f"{out / CHECKPOINT} is not a file (a folder?)" in error
    assert not trained  # refused before any training, not after it
    assert (out / CHECKPOINT / "kept.txt").read_text() == "a folder of the user's"


def test_a_lock_planted_as_a_link_is_refused_and_its_target_kept(tmp_path, cache, capsys):
    outside = tmp_path / "outside.txt"
    outside.write_text("PRECIOUS")
    out = tmp_path / "run"
    out.mkdir()
    (out / ".run.lock").symlink_to(outside)
    assert _train(out, cache) == 2
    error = capsys.readouterr().err
    assert f"{out / '.run.lock'} is a symbolic link" in error, error
    assert outside.read_text() == "PRECIOUS"  # followed, it became "pid <n>"
    assert not (out / CHECKPOINT).exists()


def test_a_dangling_link_as_the_lock_creates_nothing_at_its_target(tmp_path, cache, capsys):
    target = tmp_path / "elsewhere" / "created.txt"
    target.parent.mkdir()
    out = tmp_path / "run"
    out.mkdir()
    (out / ".run.lock").symlink_to(target)
    assert _train(out, cache) == 2
    assert "is a symbolic link" in capsys.readouterr().err
    assert not target.exists()


@pytest.mark.parametrize("kind", ["folder", "fifo"])
def test_a_lock_that_is_not_a_regular_file_is_named(tmp_path, cache, capsys, kind):
    import os

    out = tmp_path / "run"
    out.mkdir()
    lock = out / ".run.lock"
    if kind == "folder":
        lock.mkdir()
    else:
        if not hasattr(os, "mkfifo"):
            pytest.skip("no named pipes on this system")
        os.mkfifo(lock)
    assert _train(out, cache) == 2  # a FIFO must not block the open either
    error = capsys.readouterr().err
    assert str(lock) in error
    assert ("is a folder" if kind == "folder" else "is not a regular file") in error, error
    assert sorted(p.name for p in out.iterdir()) == [".run.lock"]


def test_an_out_folder_where_nothing_can_be_written_is_named(tmp_path, cache, capsys):
    from pathlib import Path

    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc on this system")
    assert _train(Path("/proc/self"), cache) == 2
    error = capsys.readouterr().err
    assert error.startswith("error: /proc/self"), error


def test_a_full_disk_is_named_and_the_previous_file_kept(tmp_path, monkeypatch):
    import errno

    from examples.driving.training.files import OutputError, write_atomically

    path = tmp_path / "results.json"
    path.write_text("the previous run")

    def fills_the_disk(handle):
        handle.write(b"half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError, match=r"results.json could not be written \(No space left on device\); the previous file is kept"):  # fmt: skip
        write_atomically(path, fills_the_disk)
    assert path.read_text() == "the previous run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]  # no temporary left


def test_torchs_short_write_on_a_full_disk_is_named(tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    from examples.driving.training import files

    def short_write(handle):  # what torch.save raises when the disk fills under it
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 509568 vs 509464")

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda folder: usage(600_000, 600_000, 0))
    with pytest.raises(files.OutputError, match=r"checkpoint.pt could not be written \(no space left on the device\); nothing was written"):  # fmt: skip
        files.write_atomically(tmp_path / "checkpoint.pt", short_write)
    # With room left, the same error is torch's own (a bug to report, not a full disk).
    monkeypatch.setattr(shutil, "disk_usage", lambda folder: usage(10**12, 0, 10**12))
    with pytest.raises(RuntimeError, match="unexpected pos"):
        files.write_atomically(tmp_path / "checkpoint.pt", short_write)
    assert list(tmp_path.iterdir()) == []
