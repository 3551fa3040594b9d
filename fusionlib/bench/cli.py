"""``python -m fusionlib.bench`` and ``fusionlib-bench``: measure fusions side by side and write the results."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from .. import __version__, list_fusions
from . import run_benchmark
from .arguments import positive_int, positive_seconds
from .machine import gemm_peak
from .presets import PRESETS
from .runner import DTYPES, MODES, PASS_ALIASES, PASSES, build_cases

DESCRIPTION = """Measure fusions side by side on this CPU: parameters, FLOPs, latency, memory, and with
--compare-naive the ratio against each fusion's plain formulation (nn.Linear modules, a loop over
chunks) with the same weights. Every fusion registered by fusionlib, or by a module given with
--import, can be measured. The token modules (BilinearAttention, BAN, CoAttention, CrossAttention, MulT,
SelfAttentionPool) are measured by its 'tokens' command: fusionlib-bench tokens --help."""


class _DefaultsHelp(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a default where there is one to show (not None, False or an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default in (None, False, [], argparse.SUPPRESS):
            return action.help or ""
        return super()._get_help_string(action) or ""


def program_name() -> str:
    """How the program was started: ``fusionlib-bench`` for the script, ``python -m fusionlib.bench``."""
    called = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return "python -m fusionlib.bench" if called in ("", "__main__.py", "-c") else called


def parse_hyperparameter(text: str) -> tuple[str, Any]:
    """``name=value`` with value read as JSON when it parses (numbers, booleans, lists), else a string."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"hyperparameters look like name=value, got {text!r}")
    name, raw = text.split("=", 1)
    try:
        return name, json.loads(raw)
    except json.JSONDecodeError:
        return name, raw


def parse_sweep(text: str) -> tuple[str, list[Any]]:
    """``name=v1,v2,...``: one run per value of a hyperparameter (for cost-versus-size plots)."""
    name, raw = parse_hyperparameter(text)
    values = (
        raw if isinstance(raw, list) else [parse_hyperparameter(f"x={v}")[1] for v in str(raw).split(",")]
    )
    if not values:
        raise argparse.ArgumentTypeError(f"--sweep {name} needs at least one value, got {text!r}")
    return name, values


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=program_name(), description=DESCRIPTION, formatter_class=_DefaultsHelp
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"%(prog)s {__version__} (fusionlib, torch {torch.__version__})",
    )
    parser.add_argument(
        "fusions", nargs="*", help=f"registered names (default: all of {', '.join(list_fusions())})"
    )
    parser.add_argument(
        "--import",
        dest="imports",
        action="append",
        default=[],
        metavar="MODULE",
        help="import MODULE first (repeatable): the module that registers your own fusions",
    )
    parser.add_argument("--preset", default="beef", help=f"{', '.join(PRESETS)}, or 'none' to give the sizes")
    parser.add_argument(
        "--input-dims", type=int, nargs="+", help="input sizes (with --preset none, or to override)"
    )
    parser.add_argument("--output-dim", type=int, help="output size")
    parser.add_argument(
        "--set",
        dest="settings",
        type=parse_hyperparameter,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a hyperparameter (repeatable): --set mm_dim=512 for every fusion, --set block.chunks=10 for one",
    )
    parser.add_argument(
        "--sweep",
        type=parse_sweep,
        metavar="NAME=V1,V2",
        help="one run per value of a hyperparameter (block.rank=1,2,4 for one fusion's)",
    )
    parser.add_argument("--batch", type=positive_int, nargs="+", default=[1, 16, 256], help="batch sizes")
    parser.add_argument("--threads", type=positive_int, nargs="+", default=[1], help="thread counts")
    parser.add_argument("--dtype", nargs="+", default=["float32"], choices=list(DTYPES), help="dtypes")
    parser.add_argument(
        "--pass",
        dest="passes",
        nargs="+",
        default=list(PASSES),
        choices=[*PASSES, *PASS_ALIASES],
        help="forward, and forward+backward (a training step's passes; 'backward' is its former name)",
    )
    parser.add_argument(
        "--mode",
        default="auto",
        choices=MODES,
        help="module mode (auto: inference for forward, training for forward+backward)",
    )
    parser.add_argument(
        "--compare-naive",
        action="store_true",
        help="also time each fusion's plain formulation, check the outputs agree, print the ratio",
    )
    parser.add_argument(
        "--min-run-time", type=positive_seconds, default=0.3, help="seconds of timing per case"
    )
    parser.add_argument("--no-peak", action="store_true", help="skip the GEMM-peak measurement")
    parser.add_argument("--json", type=Path, help="write the results (with the machine description) as JSON")
    parser.add_argument("--csv", type=Path, help="write the results as CSV")
    parser.add_argument(
        "--plot", type=Path, help="folder for plots: latency vs batch (and vs the --sweep value)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace existing --json, --csv and --plot files"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["tokens"]:  # the token modules: their own cases and presets (fusionlib.bench.tokens)
        from .tokens import main as tokens_main

        return tokens_main(argv[1:])
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit:  # argparse printed the usage and "error: argument --name: ..."
        return int(exit.code or 0)
    try:
        import_modules(args.imports)
        check_plotting(args)
        check_outputs(args)  # before measuring: a bad path must not cost the whole run
        report = run_from_args(args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(report.header())
    print(report.table())
    for line in report.skipped:
        print(f"not measured: {line}")
    if args.json:
        report.write_json(args.json)
    if args.csv:
        report.write_csv(args.csv)
    if args.plot:
        from .plots import plot_report

        for path in plot_report(report, args.plot, sweep=args.sweep):
            print(f"plot: {path}")
    return 0


def import_modules(names: Sequence[str]) -> None:
    """Import each module (from the current folder too, as ``python -m`` would); ``ValueError`` naming a
    module that cannot be imported and why."""
    if names and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    for name in names:
        try:
            importlib.import_module(name)
        except (Exception, SystemExit) as error:  # any error of the user's module, its exit() too
            raise ValueError(f"--import {name}: {type(error).__name__}: {error}") from None


def check_plotting(args: argparse.Namespace) -> None:
    """``--plot`` needs matplotlib: say so before the run, not after it."""
    if not args.plot:
        return
    try:
        import matplotlib  # noqa: F401
    except ModuleNotFoundError:
        raise ValueError(
            "--plot needs matplotlib: pip install 'torch-fusionlib[bench]' (or leave out --plot)"
        ) from None


def check_outputs(args: argparse.Namespace) -> None:
    """``--json`` and ``--csv`` are files whose folder exists (or is made now), ``--plot`` a folder; none
    replaces an earlier run's file without ``--overwrite``; a ``--plot`` of a sweep needs numbers."""
    for flag, path in (("--json", args.json), ("--csv", args.csv)):
        if path is None:
            continue
        if path.is_dir():
            raise ValueError(f"{flag} {path} is a folder; give a file name ({path / 'results'}{path.suffix})")
        if path.exists() and not args.overwrite:
            raise ValueError(
                f"{flag} {path} exists (another run's results?); choose another name or pass --overwrite"
            )
        _make_folder(flag, path.parent)
    if args.plot is not None:
        if args.plot.exists() and not args.plot.is_dir():
            raise ValueError(f"--plot {args.plot} is a file; --plot takes a folder for the pictures")
        from .plots import plot_names

        existing = [args.plot / name for name in plot_names(args.sweep) if (args.plot / name).exists()]
        if existing and not args.overwrite:
            raise ValueError(
                f"--plot {args.plot} holds {existing[0].name} already; choose another folder or pass --overwrite"
            )
        _make_folder("--plot", args.plot)
        if args.sweep and not all(_is_number(value) for value in args.sweep[1]):
            raise ValueError(
                f"--plot draws cost against --sweep {args.sweep[0]}, which needs numbers; got {args.sweep[1]} "
                "(leave out --plot, or sweep a numeric option)"
            )


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _make_folder(flag: str, folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ValueError(f"{flag}: {folder} is not a folder") from None
    except OSError as error:
        raise ValueError(f"{flag}: cannot make the folder {folder} ({error.strerror})") from None


def run_from_args(args: argparse.Namespace) -> Any:
    preset = None if args.preset == "none" else args.preset
    if preset is None and not (args.input_dims and args.output_dim):
        raise ValueError("--preset none needs --input-dims and --output-dim")
    common: dict[str, Any] = {
        "fusions": args.fusions or None,
        "preset": preset,
        "batches": args.batch,
        "dtypes": args.dtype,
        "passes": args.passes,
        "threads": args.threads,
        "mode": args.mode,
        "input_dims": args.input_dims,
        "output_dim": args.output_dim,
        "compare_naive": args.compare_naive,
        "min_run_time": args.min_run_time,
        "measure_peak": not args.no_peak,
        "progress": not args.no_progress,
    }
    settings = dict(args.settings)
    if not args.sweep:
        return run_benchmark(hyperparameters=settings, **common)
    name, values = args.sweep
    for value in values:  # every value against every fusion, before the first case runs
        build_cases(
            common["fusions"], preset, args.batch, args.dtype, args.passes, args.threads, args.mode,
            args.input_dims, args.output_dim, {**settings, name: value},
        )  # fmt: skip
    # The GEMM peak depends on the dtype and thread count only: measured once for all the values.
    if common["measure_peak"]:
        common["peaks"] = {(d, t): gemm_peak(DTYPES[d], t) for d in args.dtype for t in args.threads}
    report = None
    for value in values:
        part = run_benchmark(hyperparameters={**settings, name: value}, **common)
        for row in part.results:
            row["sweep"], row["sweep_value"] = name, value
        if report is None:
            report = part
            report.run["sweep"] = {"name": name, "values": list(values)}
            report.run["hyperparameters"] = settings
        else:
            report.results += part.results
    return report
