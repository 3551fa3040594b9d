"""The ``caption`` command's parser: ``python -m examples.driving caption {train,evaluate,compare,samples}``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..captions.model import METHODS
from ..model.backbone import LAYER_NAMES
from ..training.config import PRESETS
from .options import add_data_options, non_negative_int, positive_float, positive_int

__all__ = ["add_caption_parser"]


def _options() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(add_help=False)
    run = parser.add_argument_group("run")
    run.add_argument("--preset", default="tiny", choices=sorted(PRESETS), help="world and network sizes")
    run.add_argument(
        "--out", type=Path, default=Path("runs/captions"), help="folder for the checkpoint and results"
    )
    run.add_argument("--cache", type=Path, help="folder to keep generated splits in and reuse them from")
    run.add_argument(
        "--seed", type=non_negative_int, default=0, help="seed of the caption model (and of the samples)"
    )
    run.add_argument("--threads", type=positive_int, help="torch threads (default: torch's choice)")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the results of another run in --out (default: refuse)",
    )
    run.add_argument("--no-meteor", action="store_true", help="skip METEOR (it needs Java)")
    driver = parser.add_argument_group("driver and data")
    add_data_options(
        driver, "the rendered world, or BDD-X read from --data-dir (HDD has causes, not captions)"
    )
    driver.add_argument(
        "--data-seed", type=non_negative_int, default=0, help="seed of the generated drives and sentences"
    )
    driver.add_argument(
        "--driver-seed", type=non_negative_int, default=0, help="seed of the end-to-end driver"
    )
    driver.add_argument("--driver-steps", type=positive_int, default=600, help="training steps of the driver")
    for split in ("train", "val", "test"):
        driver.add_argument(
            f"--{split}-drives",
            type=positive_int,
            help=f"drives in the {split} split (default: the preset's)",
        )
    model = parser.add_argument_group("caption model")
    model.add_argument(
        "--method", default="beef", choices=METHODS, help="beef, or a baseline: layer2, decision"
    )
    model.add_argument(
        "--fusion", default="block", help="fusion of the layer and decision features (any registered)"
    )
    model.add_argument("--layer", default="layer2", choices=LAYER_NAMES, help="the mid-level layer fused")
    model.add_argument(
        "--fused-dim", type=positive_int, default=128, help="fused features per slot (official: 512)"
    )
    model.add_argument(
        "--caption-steps", type=positive_int, default=1500, help="training steps of the caption model"
    )
    model.add_argument("--caption-batch", type=positive_int, default=32, help="segments per step")
    model.add_argument("--caption-lr", type=positive_float, default=1e-3, help="Adam learning rate")
    model.add_argument(
        "--samples", type=positive_int, default=6, help="test segments to print explanations for"
    )
    return parser


def add_caption_parser(commands: Any) -> None:
    """Add ``caption`` and its four commands to the driving example's subparsers."""
    caption = commands.add_parser(
        "caption", help="natural-language explanations (the paper's BDD-X setting) on the synthetic world"
    )
    actions = caption.add_subparsers(dest="caption_command", metavar="CAPTION_COMMAND", required=True)
    options = _options()
    actions.add_parser(
        "train", parents=[options], help="driver, features, one caption model, its test scores"
    )
    evaluate = actions.add_parser("evaluate", parents=[options], help="score a caption checkpoint")
    evaluate.add_argument("--checkpoint", type=Path, help="default: OUT/caption.pt")
    evaluate.add_argument("--split", choices=("val", "test"), default="test")
    compare = actions.add_parser("compare", parents=[options], help="the paper's table: 3 models over seeds")
    compare.add_argument("--seeds", type=positive_int, default=3, help="caption seeds per model")
    samples = actions.add_parser(
        "samples", parents=[options], help="explanations at T=0 and T=0.3 beside the human one"
    )
    samples.add_argument("--checkpoint", type=Path, help="default: OUT/caption.pt")
