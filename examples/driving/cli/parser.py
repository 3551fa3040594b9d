"""Command line of the driving example: ``python -m examples.driving [COMMAND] [OPTIONS]``.

Commands: ``demo`` (the default: data, BEEF with BLOCK, test metrics and explanations), ``train``,
``evaluate``, ``compare`` (the paper's fusion table), ``layers`` (the layer study), ``missing`` (the
mid-level feature absent from test frames), ``attention`` (where BEEF's explainer looks, on a trained
driver), ``explain`` (a test drive as a picture strip or GIF) and ``caption`` (natural-language explanations: ``caption
train``, ``evaluate``, ``compare``, ``samples``). ``train`` runs on several processes under ``torchrun``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

import torch

from ..data.errors import DatasetError
from ..model.backbone import LAYER_NAMES
from ..model.driving import METHODS, POOLINGS
from ..studies.features import EXPLAINER_STEPS
from ..training.checkpoint import CheckpointError
from ..training.config import PRESETS, SCHEDULES
from ..training.files import check_output_folder, run_lock
from ..training.loop import CHECKPOINT
from ..training.run_folder import RunFolderError
from .caption_commands import command_caption
from .caption_parser import add_caption_parser
from .commands import (
    command_attention,
    command_demo,
    command_evaluate,
    command_explain,
    command_missing,
    command_study,
    command_train,
)
from .options import (
    add_data_options,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
    unit_fraction,
)

COMMANDS = ("demo", "train", "evaluate", "compare", "layers", "missing", "attention", "explain", "caption")


class OneLineParser(argparse.ArgumentParser):
    """An option error is one ``error:`` line naming the option, as every other error of the example."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def common_options() -> OneLineParser:
    parser = OneLineParser(add_help=False)
    group = parser.add_argument_group("run")
    group.add_argument(
        "--preset",
        help=f"sizes of world, network and run: {', '.join(PRESETS)} (default: main for demo, tiny otherwise)",
    )
    group.add_argument(
        "--frame-size", help="frame heightxwidth in pixels, e.g. 36x64 (default: the preset's)"
    )
    group.add_argument(
        "--stem-pool", action=argparse.BooleanOptionalAction,
        help="a stride-2 max-pool after the network's stem (default: the preset's; main: on, tiny and paper: off)",
    )  # fmt: skip
    group.add_argument("--steps", type=positive_int, help="training steps (default: the preset's)")
    group.add_argument("--batch-size", type=positive_int, help="samples per step (default: the preset's)")
    group.add_argument("--lr", type=positive_float, help="Adam learning rate (default: the preset's)")
    group.add_argument(
        "--warmup-steps", type=non_negative_int,
        help="steps of linear warm-up of the rate (default: the preset's 0; demo: 50)",
    )  # fmt: skip
    group.add_argument(
        "--schedule", choices=SCHEDULES,
        help="the rate after warm-up: constant, or cosine down to 0 (default: the preset's constant; demo: cosine)",
    )  # fmt: skip
    group.add_argument(
        "--explanation-weight", type=non_negative_float,
        help="weight of the explanation loss beside the driving loss's 1 (default: the preset's; main: 3)",
    )  # fmt: skip
    group.add_argument(
        "--balanced-share", type=unit_fraction,
        help="share of each batch drawn balanced over the causes, the rest uniformly (default: the preset's 0)",
    )  # fmt: skip
    group.add_argument(
        "--seed", type=non_negative_int, default=0, help="seed of the model's initialisation and batches"
    )
    group.add_argument(
        "--out", type=Path, default=Path("runs/driving"), help="folder for checkpoints and results"
    )
    group.add_argument("--threads", type=positive_int, help="torch threads (default: torch's choice)")
    group.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the results of another run in --out (default: refuse)",
    )
    group.add_argument("--no-progress", action="store_true", help="no progress bars")
    model = parser.add_argument_group("model")
    model.add_argument("--method", default="beef", help=f"explainer: {', '.join(METHODS)}")
    model.add_argument("--fusion", default="block", help="fusion of BEEF's explainer (any registered name)")
    model.add_argument(
        "--layer", default="layer3", help=f"layer fused with the trajectory: {', '.join(LAYER_NAMES)}"
    )
    model.add_argument("--detach-trajectory", action="store_true", help="stop the explanation loss at m_t")
    model.add_argument(
        "--pooling", choices=POOLINGS,
        help="how BEEF pools the fused layer: mean (the paper's, the default) or attention over its "
        "positions, guided by the trajectory",
    )  # fmt: skip
    data = parser.add_argument_group("data")
    add_data_options(
        data, "the rendered world, or HDD read from --data-dir (BDD-X is for the caption commands)"
    )
    data.add_argument("--data-seed", type=non_negative_int, default=0, help="seed of the generated drives")
    data.add_argument(
        "--train-drives", type=positive_int, help="drives in the train split (default: the preset's)"
    )
    data.add_argument("--val-drives", type=positive_int, help="drives in the validation split")
    data.add_argument("--test-drives", type=positive_int, help="drives in the test split")
    data.add_argument("--drive-seconds", type=positive_float, help="length of each drive")
    data.add_argument("--cache", type=Path, help="folder to keep generated splits in and reuse them from")
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m examples.driving", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    common = common_options()
    demo = commands.add_parser(
        "demo", parents=[common], help="the main job: train BEEF with BLOCK, test, explain"
    )
    demo.add_argument(
        "--explainer-steps", type=positive_int, default=EXPLAINER_STEPS,
        help="steps of each explainer fitted on the frozen driver after joint training",
    )  # fmt: skip
    train_parser = commands.add_parser("train", parents=[common], help="train a model (resumes from --out)")
    train_parser.add_argument(
        "--no-resume", action="store_true", help="start over even if --out has a checkpoint"
    )
    train_parser.add_argument(
        "--checkpoint-every", type=positive_int, default=200, help="steps between checkpoints"
    )
    evaluate = commands.add_parser("evaluate", parents=[common], help="evaluate a checkpoint")
    evaluate.add_argument("--checkpoint", type=Path, help="default: OUT/checkpoint.pt")
    evaluate.add_argument("--split", choices=("val", "test"), default="test")
    for name, text in (("compare", "the fusion table over seeds"), ("layers", "BEEF's mAP by fused layer")):
        study = commands.add_parser(name, parents=[common], help=text)
        study.add_argument("--seeds", type=positive_int, default=3, help="training seeds per method")
        study.add_argument(
            "--frozen-backbone", action="store_true", help="train one driver, then explainers only"
        )
        study.add_argument(
            "--explainer-steps",
            type=positive_int,
            default=EXPLAINER_STEPS,
            help="steps per explainer when frozen",
        )
        if name == "compare":
            study.add_argument("--fusions", nargs="+", help="fusions to compare (default: all registered)")
            study.add_argument(
                "--joint", action="store_true",
                help="the paper's protocol for the headline rows: BEEF (--fusion), Multi-head and --layer "
                "alone, each trained jointly with the driver as the main job trains it, scored as trained",
            )  # fmt: skip
    missing = commands.add_parser(
        "missing", parents=[common], help="BEEF's mAP with the mid-level feature absent from test frames"
    )
    missing.add_argument("--seeds", type=positive_int, default=3, help="training seeds per method")
    missing.add_argument(
        "--explainer-steps", type=positive_int, default=EXPLAINER_STEPS, help="steps per explainer"
    )
    missing.add_argument(
        "--fractions", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0],
        help="fractions of the test frames without the feature",
    )  # fmt: skip
    missing.add_argument(
        "--modality-dropout", type=float, default=0.3, help="rate of the explainer trained to do without"
    )
    attention = commands.add_parser(
        "attention", parents=[common],
        help="where BEEF's explainer looks: pooled by mean and by attention on a trained model's frozen driver",
    )  # fmt: skip
    attention.add_argument("--checkpoint", type=Path, help="the trained model (default: OUT/checkpoint.pt)")
    attention.add_argument(
        "--seeds", type=positive_int, default=3, help="explainer seeds per pooling: --seed, --seed + 1, ..."
    )
    attention.add_argument(
        "--explainer-steps", type=positive_int, default=EXPLAINER_STEPS, help="steps per explainer"
    )
    explain = commands.add_parser("explain", parents=[common], help="draw a test drive with the explanations")
    explain.add_argument("--checkpoint", type=Path, help="default: OUT/checkpoint.pt")
    explain.add_argument("--drive", type=non_negative_int, default=0, help="test drive to draw")
    explain.add_argument("--start", type=non_negative_int, default=0, help="first frame of the drive")
    explain.add_argument("--frames", type=positive_int, default=10, help="frames in the picture")
    explain.add_argument(
        "--stride", type=positive_int, default=3, help="frames between two panels of the strip"
    )
    explain.add_argument(
        "--gif", action="store_true", help="an animated GIF of every frame instead of a strip"
    )
    add_caption_parser(commands)
    return parser


HANDLERS = {
    "demo": command_demo,
    "train": command_train,
    "evaluate": command_evaluate,
    "compare": command_study,
    "layers": command_study,
    "missing": command_missing,
    "attention": command_attention,
    "explain": command_explain,
    "caption": command_caption,
}


def output_lock(args: argparse.Namespace) -> contextlib.AbstractContextManager[None]:
    """The lock of ``--out`` for the command's run, after checking that ``--out`` can hold it; none for a
    process of a distributed run other than the first (they share the first's folder and lock)."""
    out = getattr(args, "out", None)
    if out is None or int(os.environ.get("RANK", "0")) != 0:
        return contextlib.nullcontext()
    check_output_folder(out, (CHECKPOINT,))
    return run_lock(out)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in (*COMMANDS, "-h", "--help"):
        argv = ["demo", *argv]
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit:  # argparse printed the usage and "error: argument --name: ..."
        return int(exit.code or 0)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        with output_lock(args):
            HANDLERS[args.command](args)
    except (ValueError, CheckpointError, DatasetError, RunFolderError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0
