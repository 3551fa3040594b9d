"""``python -m examples.driving caption train / evaluate / compare / samples``: what each command does."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..captions.analysis import PROBED, probe_accuracies
from ..captions.metrics import require_java
from ..captions.model import METHODS, CaptionConfig, CaptionNet
from ..captions.pipeline import (
    CaptionRun,
    Prepared,
    evaluate,
    generate,
    load_captioner,
    prepare,
    save_captioner,
    train_captioner,
)
from ..training.files import write_csv_atomically, write_json_atomically, write_text_atomically
from ..training.run_folder import RunFolderError, check_record_owner, run_identity

__all__ = ["command_caption"]

CHECKPOINT = "caption.pt"
METRICS = (("bleu4", "BLEU-4"), ("meteor", "METEOR"), ("cider", "CIDEr-D"))
PARTS = (
    ("grammatical", "a phrasing of the grammar"),
    ("reason", "right reason"),
    ("color", "right paint"),
    ("side", "right side"),
)
"""`..captions.analysis.part_accuracies`, in % of the test segments (of those naming a paint or a side)."""


def _run(args: argparse.Namespace) -> CaptionRun:
    drives = {
        split: count
        for split, count in (
            ("train", args.train_drives),
            ("val", args.val_drives),
            ("test", args.test_drives),
        )
        if count is not None
    }
    return CaptionRun(
        preset=args.preset,
        data_seed=args.data_seed,
        driver_seed=args.driver_seed,
        driver_steps=args.driver_steps,
        caption_steps=args.caption_steps,
        caption_batch=args.caption_batch,
        caption_lr=args.caption_lr,
        drives=drives,
        data=args.data,
        data_dir=_data_dir(args),
    )


def _data_dir(args: argparse.Namespace) -> str | None:
    return None if args.data_dir is None else str(args.data_dir)


def _config(args: argparse.Namespace, method: str | None = None) -> CaptionConfig:
    return CaptionConfig(
        method=method or args.method, fusion=args.fusion, layer=args.layer, fused_dim=args.fused_dim
    )


def _row(label: str, scores: dict[str, float]) -> str:
    values = "  ".join(f"{scores[key]:7.2f}" if key in scores else "    n/a" for key, _ in METRICS)
    return f"  {label:<14} {values}"


def _header() -> str:
    return f"  {'model':<14} " + "  ".join(f"{name:>7}" for _, name in METRICS)


def _print_samples(
    prepared: Prepared, model: CaptionNet, split: str, count: int, seed: int
) -> list[dict[str, str]]:
    part = prepared.splits[split]
    picked = np.sort(
        np.random.default_rng(seed).choice(
            len(part.segments), size=min(count, len(part.segments)), replace=False
        )
    )
    inputs = part.inputs(prepared.vocabulary, model.config.layer).take(picked)
    greedy = generate(model, inputs, prepared.vocabulary)
    sampled = [generate(model, inputs, prepared.vocabulary, temperature=0.3, seed=seed + k) for k in range(2)]
    rows = []
    for row, index in enumerate(picked):
        segments = part.segments
        rows.append(
            {
                "drive": str(int(segments.drive[index])),
                "frames": f"{int(segments.start[index])}-{int(segments.stop[index])}",
                "human": f"{segments.actions[index]} {segments.justifications[index]}",
                "T=0": greedy[row],
                "T=0.3 (a)": sampled[0][row],
                "T=0.3 (b)": sampled[1][row],
            }
        )
        print(f"segment {index} (test drive {rows[-1]['drive']}, frames {rows[-1]['frames']})")
        for key in ("human", "T=0", "T=0.3 (a)", "T=0.3 (b)"):
            print(f"  {key:<10} {rows[-1][key]}")
    return rows


def caption_train(args: argparse.Namespace) -> None:
    if not args.no_meteor:
        require_java()
    start = time.perf_counter()
    identity = run_identity(args)
    check_record_owner(args.out / "caption-train.json", identity, overwrite=args.overwrite)
    if not (args.out / "caption-train.json").exists():  # a checkpoint whose run left no record
        _refuse_unrecorded(args.out / CHECKPOINT, args.overwrite)
    run, config = _run(args), _config(args)
    prepared = prepare(run, ("train", "val", "test"), cache=args.cache, progress=not args.no_progress)
    segments = {split: len(part.segments) for split, part in prepared.splits.items()}
    print(f"segments: {segments}; vocabulary: {len(prepared.vocabulary)} words")
    model, losses = train_captioner(config, prepared, seed=args.seed)
    results: dict[str, Any] = {
        "run": identity,
        "config": config.label,
        "segments": segments,
        "final_loss": float(np.mean(losses[-100:])),
    }
    print(_header())
    for split in ("val", "test"):
        scores, _ = evaluate(model, prepared, split, meteor=not args.no_meteor)
        results[split] = scores
        print(_row(f"{config.label} {split}", scores))
    test = results["test"]
    print(
        f"driver on test: course MAE {test['course_mae']:.2f} deg, acceleration MAE {test['acceleration_mae']:.3f} m/s^2"
    )
    results["samples"] = _print_samples(prepared, model, "test", args.samples, args.seed)
    save_captioner(args.out / CHECKPOINT, config, prepared, model, args.seed)
    results["seconds"] = round(time.perf_counter() - start, 1)
    write_json_atomically(args.out / "caption-train.json", results)
    print(f"done in {results['seconds']:.0f} s; checkpoint and results in {args.out}")


def _refuse_unrecorded(checkpoint: Path, overwrite: bool) -> None:
    if checkpoint.exists() and not overwrite:
        raise RunFolderError(
            f"{checkpoint} holds a caption model whose run left no caption-train.json; this command would "
            "replace it. Choose another --out for this run, or pass --overwrite to replace that one"
        )


def caption_evaluate(args: argparse.Namespace) -> None:
    if not args.no_meteor:
        require_java()
    path = args.checkpoint or args.out / CHECKPOINT
    config, prepared, model = load_captioner(
        path, (args.split,), data_dir=_data_dir(args), cache=args.cache, progress=not args.no_progress
    )
    record = args.out / f"caption-evaluate-{args.split}.json"
    identity = {"checkpoint": str(Path(path).resolve())}  # re-evaluating one model refreshes its record
    check_record_owner(record, identity, overwrite=args.overwrite)
    scores, _hypotheses = evaluate(model, prepared, args.split, meteor=not args.no_meteor)
    print(_header())
    print(_row(f"{config.label} {args.split}", scores))
    write_json_atomically(record, {"run": identity, "config": config.label, "scores": scores})


def caption_samples(args: argparse.Namespace) -> None:
    path = args.checkpoint or args.out / CHECKPOINT
    _, prepared, model = load_captioner(
        path, ("test",), data_dir=_data_dir(args), cache=args.cache, progress=not args.no_progress
    )
    identity = {"checkpoint": str(Path(path).resolve())}
    check_record_owner(args.out / "caption-samples.json", identity, overwrite=args.overwrite)
    rows = _print_samples(prepared, model, "test", args.samples, args.seed)
    write_json_atomically(args.out / "caption-samples.json", {"run": identity, "samples": rows})


def caption_compare(args: argparse.Namespace) -> None:
    """The paper's BDD-X table: BEEF, Layer 2 and Decision features over seeds, one frozen driver."""
    if not args.no_meteor:
        require_java()
    start = time.perf_counter()
    identity = run_identity(args)
    check_record_owner(args.out / "caption-compare.json", identity, overwrite=args.overwrite)
    run = _run(args)
    prepared = prepare(run, ("train", "test"), cache=args.cache, progress=not args.no_progress)
    probes = _probes(prepared, args.layer)
    table: dict[str, list[dict[str, float]]] = {}
    for method in METHODS:
        config = _config(args, method)
        for seed in range(args.seeds):
            model, _ = train_captioner(config, prepared, seed=seed, log=lambda _: None)
            scores, _ = evaluate(model, prepared, "test", meteor=not args.no_meteor)
            table.setdefault(config.label, []).append(scores)
            print(_row(f"{config.label} s{seed}", scores))
    summary = {
        label: {
            key: (float(np.mean([r[key] for r in runs])), float(np.std([r[key] for r in runs])))
            for key in runs[0]
        }
        for label, runs in table.items()
    }
    _write_table(args.out, summary, args.seeds, time.perf_counter() - start, identity, probes)


def _probes(prepared: Prepared, layer: str) -> dict[str, dict[str, tuple[float, float]]]:
    """`probe_accuracies` of the fused layer and of the decision features (the synthetic world only)."""
    train, test = prepared.splits["train"], prepared.splits["test"]
    if not train.segments.reasons:
        return {}
    return {
        name: probe_accuracies(
            train.features.layers[key], train.segments, test.features.layers[key], test.segments
        )
        for name, key in ((layer, layer), ("decision", "output"))
    }


def _write_table(
    out: Path,
    summary: dict[str, dict[str, tuple[float, float]]],
    seeds: int,
    seconds: float,
    identity: dict[str, Any],
    probes: dict[str, dict[str, tuple[float, float]]],
) -> None:
    present = [(key, name) for key, name in METRICS if key in next(iter(summary.values()))]
    lines = [
        "| model | " + " | ".join(name for _, name in present) + " |",
        "|---|" + "---|" * len(present),
    ]
    for label, values in summary.items():
        lines.append(
            f"| {label} | "
            + " | ".join(f"{values[k][0]:.2f} ± {values[k][1]:.2f}" for k, _ in present)
            + " |"
        )
    parts = [(key, name) for key, name in PARTS if key in next(iter(summary.values()))]
    if parts:
        lines += [
            "",
            "| model | " + " | ".join(name for _, name in parts) + " |",
            "|---|" + "---|" * len(parts),
        ]
        lines += [
            f"| {label} | " + " | ".join(_mean_std(*values[k]) for k, _ in parts) + " |"
            for label, values in summary.items()
        ]
    if probes:
        lines += [
            "",
            "| frozen feature (linear probe) | reason | paint | side |",
            "|---|---|---|---|",
            *(
                f"| {name} | " + " | ".join(_probe_cell(*accuracy[part]) for part in PROBED) + " |"
                for name, accuracy in probes.items()
            ),
        ]
    text = "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomically(out / "caption-compare.md", text)
    write_csv_atomically(
        out / "caption-compare.csv",
        ["model", *(f"{k}_{stat}" for k, _ in present for stat in ("mean", "std"))],
        ([label, *(f"{v:.4f}" for k, _ in present for v in values[k])] for label, values in summary.items()),
    )
    write_json_atomically(
        out / "caption-compare.json",
        {"run": identity, "seeds": seeds, "seconds": round(seconds, 1), "summary": summary, "probes": probes},
    )
    print(f"test segments, mean ± std over {seeds} seeds:\n{text}done in {seconds:.0f} s; tables in {out}")


def _probe_cell(accuracy: float, majority: float) -> str:
    """A probe's test accuracy and, in brackets, that of always giving the most common answer."""
    return "n/a" if np.isnan(accuracy) else f"{accuracy:.1f} ({majority:.1f})"


def _mean_std(mean: float, std: float) -> str:
    """``mean ± std`` to one decimal; ``n/a`` where no test segment has the part (a world without it)."""
    return "n/a" if np.isnan(mean) else f"{mean:.1f} ± {std:.1f}"


HANDLERS = {
    "train": caption_train,
    "evaluate": caption_evaluate,
    "compare": caption_compare,
    "samples": caption_samples,
}


def command_caption(args: argparse.Namespace) -> None:
    HANDLERS[args.caption_command](args)
