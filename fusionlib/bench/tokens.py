"""``fusionlib-bench tokens``: the token modules timed side by side with their peers' formulations.

Each case builds a token module at a preset's sizes, and its peer formulation with the same weights
(`fusionlib.tokens.plain`): BAN's ``einsum``, MCAN's and MulT's explicit ``softmax(QKᵀ)`` attention,
MCAN's ``AttFlat``. ``bilinear_attention_broadcast`` times BilinearAttention against the path that forms
every pair's features. Inputs are padded on both sides (each row keeps a real token, since a peer's
formulation gives NaN on an empty one). ``bfloat16`` runs the step under CPU autocast.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from .. import tokens
from ..analytics import count_parameters
from ..tokens.plain import plain_formulation
from .arguments import check_inputs_fit, positive_int, positive_odd_int, positive_seconds
from .memory import peak_step_memory
from .runner import timed

__all__ = ["TOKEN_MODULES", "TOKEN_PRESETS", "TokenCase", "main", "run_token_case"]


@dataclass(frozen=True)
class TokenPreset:
    """Token counts and widths of a benchmark geometry."""

    name: str
    lengths: tuple[int, ...]
    widths: tuple[int, ...]
    about: str


TOKEN_PRESETS = {
    "vqa36": TokenPreset("vqa36", (36, 14), (2048, 1024), "36 image regions x 14 question words"),
    "vqa100": TokenPreset("vqa100", (100, 14), (2048, 1024), "100 image regions x 14 question words"),
    "mcan_small": TokenPreset(
        "mcan_small", (14, 100), (512, 2048), "MCAN-small: 14 words (512), 100 regions"
    ),
    "mult": TokenPreset(
        "mult", (50, 375, 500), (300, 74, 35), "MulT on MOSEI: text 50, audio 375, video 500"
    ),
}


def _bilinear(preset: TokenPreset) -> nn.Module:
    x_dim, y_dim = preset.widths[:2]
    return tokens.BilinearAttention(x_dim, y_dim, glimpses=8, hidden=1024, k=3)


def _ban(preset: TokenPreset) -> nn.Module:
    x_dim, y_dim = preset.widths[:2]
    return tokens.BAN(x_dim, y_dim, glimpses=4, hidden=512, k=3, k_pool=1, readout="sum")


def _co_attention(preset: TokenPreset) -> nn.Module:
    x_dim, y_dim = preset.widths[:2]
    return tokens.CoAttention(x_dim, y_dim, dim=512, heads=8, layers=6)


def _cross(preset: TokenPreset) -> nn.Module:
    if preset.name == "mult":  # text over audio, as one of MulT's crossmodal encoders
        return tokens.CrossAttention(30, 30, heads=5, layers=5, dropout=0.1, shared_norm=True,
                                     scale_embeddings=True, positions=True)  # fmt: skip
    return tokens.CrossAttention(preset.widths[0], preset.widths[1], dim=512, heads=8, layers=1)


TOKEN_MODULES: dict[str, tuple[Callable[[TokenPreset], nn.Module], dict[str, Any], tuple[str, ...]]] = {
    "bilinear_attention": (_bilinear, {}, ("vqa36", "vqa100")),
    "bilinear_attention_broadcast": (_bilinear, {"broadcast": True}, ("vqa36", "vqa100")),
    "ban": (_ban, {}, ("vqa36", "vqa100")),
    "co_attention": (_co_attention, {}, ("mcan_small",)),
    "cross_attention": (_cross, {}, ("mcan_small", "mult")),
    "self_attention_pool": (lambda p: tokens.SelfAttentionPool(p.widths[0]), {}, ("mcan_small",)),
    "mult": (lambda p: tokens.MulT(p.widths, 1), {}, ("mult",)),
}
"""Each benchmarked module: how it is built at a preset, its peer formulation's options, its presets."""


@dataclass(frozen=True)
class TokenCase:
    module: str
    preset: str
    batch: int
    pass_name: str
    dtype: str
    threads: int


def _inputs(case: TokenCase, seed: int = 0) -> tuple[list[Tensor], list[Tensor]]:
    """Padded token sets and their masks: each row keeps between half and all of its tokens."""
    generator = torch.Generator().manual_seed(seed)
    preset = TOKEN_PRESETS[case.preset]
    streams, masks = [], []
    for length, width in zip(preset.lengths, preset.widths):
        streams.append(torch.randn(case.batch, length, width, generator=generator))
        kept = torch.randint((length + 1) // 2, length + 1, (case.batch,), generator=generator)
        masks.append(torch.arange(length) < kept[:, None])
    if case.module == "cross_attention" and case.preset == "mult":  # text over audio, already 30 wide
        streams = [torch.randn(case.batch, n, 30, generator=generator) for n in preset.lengths[:2]]
        masks = masks[:2]
    return streams, masks


def _call(module: nn.Module, case: TokenCase, streams: list[Tensor], masks: list[Tensor], plain: bool) -> Any:
    if case.module == "mult":
        return module(*streams) if plain else module(*streams, masks=masks)
    if case.module == "self_attention_pool":
        return module(streams[0], masks[0])
    return module(streams[0], streams[1], masks[0], masks[1])


def _step(module: nn.Module, case: TokenCase, plain: bool) -> tuple[Callable[[], Any], list[Tensor]]:
    streams, masks = _inputs(case)
    if case.module == "mult" and plain:
        # The original MulT has no masks: its streams are unpadded, and so are fusionlib's in this case.
        masks = [torch.ones_like(m) for m in masks]
    training = case.pass_name == "forward+backward"
    module.train(training)
    autocast = case.dtype == "bfloat16"

    def forward() -> Any:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            return _call(module, case, streams, masks, plain)

    if not training:

        def inference() -> Any:
            with torch.inference_mode():
                return forward()

        inference()
        return inference, streams
    for stream in streams:
        stream.requires_grad_(True)
    with torch.no_grad():
        outputs = forward()
    grads = [torch.randn_like(o) for o in (outputs if isinstance(outputs, tuple) else (outputs,))]

    def forward_backward() -> None:
        for parameter in module.parameters():
            parameter.grad = None
        out = forward()
        torch.autograd.backward(list(out) if isinstance(out, tuple) else [out], grads)

    forward_backward()
    return forward_backward, streams


def run_token_case(case: TokenCase, min_run_time: float = 0.3, rounds: int = 3) -> dict[str, Any]:
    """One case, both formulations, in ``rounds`` alternating rounds (odd): the median round's median and
    IQR of each, peak memory, the ratio. More rounds steady the ratio of steps too long to be timed more
    than once per round, whose IQR then reads 0."""
    if rounds < 1 or rounds % 2 == 0:
        raise ValueError(f"rounds must be a positive odd number, got {rounds}")
    torch.set_num_threads(case.threads)
    build, plain_options, _ = TOKEN_MODULES[case.module]
    torch.manual_seed(0)
    module = build(TOKEN_PRESETS[case.preset])
    plain = plain_formulation(module, **plain_options)
    ours, theirs = _step(module, case, plain=False), _step(plain, case, plain=True)
    timings: list[list[tuple[float, float]]] = [[], []]
    for _ in range(rounds):
        for slot, (step, _) in enumerate((ours, theirs)):
            timings[slot].append(timed(step, case.threads, min_run_time / rounds))
    (median, iqr), (plain_median, plain_iqr) = (sorted(r)[rounds // 2] for r in timings)
    existing = list(module.parameters())
    # Peak memory in float32 only: under autocast, the dispatch-level tracker meets the casts autocast
    # inserts above it, and BAN's einsum then multiplies a float32 weight by a bfloat16 input.
    measure_memory = case.dtype == "float32"
    return {
        **asdict(case),
        "parameters": count_parameters(module),
        "median_ms": median * 1e3,
        "iqr_ms": iqr * 1e3,
        "plain_median_ms": plain_median * 1e3,
        "plain_iqr_ms": plain_iqr * 1e3,
        "speedup": plain_median / median,
        "peak_mb": peak_step_memory(ours[0], existing + ours[1]) / 2**20 if measure_memory else None,
        "plain_peak_mb": peak_step_memory(theirs[0], existing + theirs[1]) / 2**20
        if measure_memory
        else None,
    }


def token_cases(modules: Sequence[str], presets: Sequence[str] | None, batches: Sequence[int],
                passes: Sequence[str], dtypes: Sequence[str], threads: Sequence[int]) -> list[TokenCase]:  # fmt: skip
    """Every combination, each module at its presets (or those of ``presets`` it runs at)."""
    cases = []
    for name in modules:
        if name not in TOKEN_MODULES:
            raise ValueError(f"unknown token module {name!r}; known: {', '.join(TOKEN_MODULES)}")
        for preset in TOKEN_MODULES[name][2]:
            if presets and preset not in presets:
                continue
            for batch in batches:
                lengths, widths = TOKEN_PRESETS[preset].lengths, TOKEN_PRESETS[preset].widths
                check_inputs_fit(
                    f"{name} at batch {batch} ({preset})",
                    batch * sum(n * d for n, d in zip(lengths, widths)),
                    torch.float32,
                )
                for pass_name in passes:
                    for dtype in dtypes:
                        for count in threads:
                            cases.append(TokenCase(name, preset, batch, pass_name, dtype, count))
    if not cases:
        raise ValueError(f"no case: {list(modules)} run at none of the presets {list(presets or [])}")
    return cases


def format_row(row: dict[str, Any]) -> str:
    memory = "-" if row["peak_mb"] is None else f"{row['peak_mb']:.1f} / {row['plain_peak_mb']:.1f}"
    return (f"| {row['module']} | {row['preset']} | {row['batch']} | {row['pass_name']} | {row['dtype']} | "
            f"{row['median_ms']:.3f} ± {row['iqr_ms']:.3f} | {row['plain_median_ms']:.3f} ± {row['plain_iqr_ms']:.3f} | "
            f"{row['speedup']:.2f}x | {memory} |")  # fmt: skip


HEADER = ("| module | preset | batch | pass | dtype | fusionlib ms (IQR) | peer ms (IQR) | ratio | peak MB, fusionlib / peer |\n"
          "|---|---|---|---|---|---|---|---|---|")  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fusionlib-bench tokens", description=__doc__.split("\n\n")[0])
    parser.add_argument("modules", nargs="*", help=f"default: all of {', '.join(TOKEN_MODULES)}")
    parser.add_argument(
        "--preset", nargs="+", choices=list(TOKEN_PRESETS), help="presets (default: each module's)"
    )
    parser.add_argument("--batch", type=positive_int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--pass", dest="passes", nargs="+", default=["forward", "forward+backward"],
                        choices=["forward", "forward+backward"])  # fmt: skip
    parser.add_argument("--dtype", nargs="+", default=["float32"], choices=["float32", "bfloat16"])
    parser.add_argument("--threads", type=positive_int, nargs="+", default=[1])
    parser.add_argument("--min-run-time", type=positive_seconds, default=0.3)
    parser.add_argument("--rounds", type=positive_odd_int, default=3,
                        help="alternating rounds per case (odd; the median round is reported)")  # fmt: skip
    parser.add_argument("--json", type=Path, help="write the rows as JSON (refuses to replace a file)")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit:  # argparse printed the usage and "error: argument --name: ..."
        return int(exit.code or 0)
    try:
        if args.json is not None and args.json.exists():
            raise ValueError(f"--json {args.json} exists (another run's results?); choose another name")
        cases = token_cases(args.modules or list(TOKEN_MODULES), args.preset, args.batch, args.passes,
                            args.dtype, args.threads)  # fmt: skip
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(HEADER, flush=True)
    rows = []
    for case in cases:
        rows.append(run_token_case(case, args.min_run_time, args.rounds))
        print(format_row(rows[-1]), flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"torch": torch.__version__, "rows": rows}, indent=2) + "\n")
    return 0
