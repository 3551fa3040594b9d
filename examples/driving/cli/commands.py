"""What each command of the driving example does (the parser is in `.cli`)."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import fusionlib as fl

from ..data.samples import describe
from ..evaluation.drawings import describe_frame, explanation_gif, explanation_strip
from ..evaluation.metrics import FOREGROUND
from ..evaluation.scoring import predict, score
from ..model.driving import ModelConfig
from ..studies.absence import AbsenceStudy, run_absence_study, write_absence_outputs
from ..studies.attention import AttentionStudy, run_attention_study, write_attention_outputs
from ..studies.comparison import (
    Study,
    fusion_study_configs,
    layer_study_configs,
    plot_layers,
    plot_methods,
    run_study,
    summarize,
    write_outputs,
)
from ..studies.headline import headline_configs, headline_table
from ..studies.main_job import MAIN_JOB_SCHEDULE, MainJob, run_main_job
from ..training.config import Preset, get_preset
from ..training.distributed import init_process, shutdown
from ..training.files import write_json_atomically
from ..training.loop import (
    CHECKPOINT,
    RunConfig,
    current_layout,
    load_model,
    train,
    without_steps,
)
from ..training.run_folder import check_checkpoint_owner, check_record_owner, run_identity
from ..training.source import DataSource, load_split


def resolve_preset(
    args: argparse.Namespace,
    trained: Preset | None = None,
    defaults: dict[str, Any] | None = None,
    default_preset: str = "tiny",
) -> Preset:
    """The preset named by ``--preset`` (else the one a checkpoint was trained with, else
    ``default_preset``), then ``defaults`` (the command's own, for settings the preset leaves open), then
    the command line's overrides."""
    if trained is not None and args.preset is not None and args.preset != trained.name:
        raise ValueError(f"the checkpoint was trained with preset {trained.name!r}, not {args.preset!r}")
    preset = trained or get_preset(args.preset or default_preset)
    if trained is None and defaults:
        preset = preset.replace(**defaults)
    changes: dict[str, Any] = {
        "steps": args.steps,
        "batch_size": args.batch_size,
        "learning_rate": args.lr,
        "train_drives": args.train_drives,
        "val_drives": args.val_drives,
        "test_drives": args.test_drives,
        "drive_seconds": args.drive_seconds,
        "warmup_steps": args.warmup_steps,
        "schedule": args.schedule,
        "explanation_weight": args.explanation_weight,
        "balanced_share": args.balanced_share,
    }
    if args.frame_size is not None:
        if trained is not None:
            raise ValueError(
                f"--frame-size cannot change a trained model's frames ({trained.world.height}x{trained.world.width})"
            )
        changes["height"], changes["width"] = parse_frame_size(args.frame_size)
    if args.stem_pool is not None and args.stem_pool != preset.backbone.stem_pool:
        if trained is not None:
            flag = "--stem-pool" if args.stem_pool else "--no-stem-pool"
            trained_with = "with" if trained.backbone.stem_pool else "without"
            raise ValueError(f"{flag} cannot change a trained model's network (trained {trained_with} it)")
        changes["backbone"] = dataclasses.replace(preset.backbone, stem_pool=args.stem_pool)
    return preset.replace(**{name: value for name, value in changes.items() if value is not None})


def parse_frame_size(text: str) -> tuple[int, int]:
    try:
        height, width = (int(part) for part in text.lower().replace("\u00d7", "x").split("x"))
    except ValueError:
        raise ValueError(f"--frame-size must look like HEIGHTxWIDTH (e.g. 36x64), got {text!r}") from None
    return height, width


def model_config(args: argparse.Namespace) -> ModelConfig:
    return ModelConfig(
        method=args.method,
        fusion=args.fusion,
        layer=args.layer,
        detach_trajectory=args.detach_trajectory,
        pooling=args.pooling or "mean",
    )


def data_source(args: argparse.Namespace) -> DataSource:
    return DataSource(args.data, args.data_dir, args.data_seed, args.cache, not args.no_progress)


def print_scores(result: dict[str, Any], title: str) -> None:
    print(f"\n{title}")
    if "ap" in result:
        print(f"  {'cause':<22}{'AP':>8}{'chance':>9}")
        for cause in FOREGROUND:
            print(f"  {cause:<22}{_number(result['ap'][cause]):>8}{_number(result['chance_ap'][cause]):>9}")
        print(f"  {'mAP':<22}{_number(result['map']):>8}{_number(result['chance_map']):>9}")
        if result.get("absent_causes"):
            print(f"  (no frame of {', '.join(result['absent_causes'])} here: left out of both mAPs)")
    print(f"  driver error (mean L2 over the 6 future points): {result['driver_error_m']:.2f} m")


def _number(value: float) -> str:
    return "n/a" if np.isnan(value) else f"{value:.2f}"


def command_demo(args: argparse.Namespace) -> None:
    run = RunConfig(
        preset=resolve_preset(args, defaults=MAIN_JOB_SCHEDULE, default_preset="main"),
        model=model_config(args),
        seed=args.seed,
    )
    print(
        f"BEEF on a synthetic driving world: {run.model.label} on {run.model.layer}, preset {run.preset.name!r}"
    )
    job = MainJob(
        run, data_source(args), args.out, args.explainer_steps, args.overwrite, not args.no_progress
    )
    result = run_main_job(job)
    scores = result.scores
    print_scores(scores, f"test drives ({scores['frames']} frames), {run.model.label} on {run.model.layer}")
    if result.headline is not None:
        print(
            f"  (after joint training alone, before the explainer phase: mAP {result.headline.joint_map:.2f})"
        )
        print()
        print(headline_table(result.headline))
    print("\nexplanations of a few test frames:")
    for drive, frame, text in result.explained:
        print(f"  drive {drive} frame {frame:>3}: {text}")
    print(f"\ndone in {scores['seconds']:.0f} s; checkpoint and results in {args.out}")


def command_train(args: argparse.Namespace) -> None:
    process = init_process()
    try:
        if args.threads is None and process.distributed:
            torch.set_num_threads(1)
        preset = resolve_preset(args)
        run = RunConfig(preset=preset, model=model_config(args), seed=args.seed)
        if process.is_main:
            # --no-resume starts this run over; another run's files are replaced only with --overwrite.
            checkpoint, identity = args.out / CHECKPOINT, without_steps(run.to_dict())
            check_checkpoint_owner(
                checkpoint, run.to_dict(), overwrite=args.overwrite, same_run=without_steps
            )
            check_record_owner(args.out / "train.json", identity, overwrite=args.overwrite)
        data = load_split(preset, "train", data_source(args), process)
        log = print if process.is_main else (lambda message: None)
        log(describe(data, "train"))
        trained = train(
            run,
            data,
            args.out,
            process=process,
            resume=not (args.no_resume or args.overwrite),
            checkpoint_every=args.checkpoint_every,
            progress=not args.no_progress,
            log=log,
        )
        if process.is_main:
            validation = load_split(preset, "val", data_source(args))
            result = score(validation, predict(trained.model, validation))
            print_scores(result, f"validation drives ({result['frames']} frames)")
            summary = {
                "run": without_steps(run.to_dict()),
                "config": run.to_dict(),
                "processes": process.world_size,
                "final_losses": trained.losses[-1] if trained.losses else None,
                "val": result,
            }
            write_json_atomically(args.out / "train.json", summary)
            print(f"checkpoint: {args.out / CHECKPOINT}")
    finally:
        shutdown(process)


def checkpoint_path(args: argparse.Namespace) -> Path:
    return args.checkpoint if args.checkpoint is not None else args.out / CHECKPOINT


def command_evaluate(args: argparse.Namespace) -> None:
    run, model = load_model(checkpoint_path(args))
    check_checkpoint_owner(
        args.out / CHECKPOINT, run.to_dict(), overwrite=args.overwrite, same_run=current_layout
    )
    preset = resolve_preset(args, run.preset)
    data = load_split(preset, args.split, data_source(args))
    record = args.out / f"evaluate-{args.split}.json"
    identity = {"trained": run.to_dict()}  # re-evaluating the same model refreshes its record
    check_record_owner(record, identity, overwrite=args.overwrite)
    result = score(data, predict(model, data, progress=not args.no_progress))
    print_scores(result, f"{run.model.label}, {args.split} drives ({result['frames']} frames)")
    write_json_atomically(record, {"run": identity, "config": run.to_dict(), args.split: result})


def command_study(args: argparse.Namespace) -> None:
    joint = getattr(args, "joint", False)
    if joint and (args.frozen_backbone or args.fusions):
        raise ValueError(
            "compare --joint trains the headline rows (BEEF with --fusion, Multi-head, --layer alone) "
            "jointly with the driver: leave out --frozen-backbone and --fusions"
        )
    # --joint: the paper's protocol on the main job's driver (its preset and schedule).
    preset = (
        resolve_preset(args, defaults=MAIN_JOB_SCHEDULE, default_preset="main")
        if joint
        else resolve_preset(args)
    )
    base = RunConfig(preset=preset, model=model_config(args), seed=args.seed)
    if args.seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {args.seeds}")
    seeds = [args.seed + offset for offset in range(args.seeds)]
    if joint:
        configs = headline_configs(ModelConfig(fusion=args.fusion, layer=args.layer))
    elif args.command == "compare":
        fusions = args.fusions or fl.list_fusions()
        for fusion in fusions:
            fl.get_fusion_class(fusion)
        configs = fusion_study_configs(fusions, args.layer)
    else:
        configs = [*layer_study_configs(args.fusion), ModelConfig(method="multihead")]
    identity = run_identity(args)
    check_record_owner(args.out / f"{args.command}.json", identity, overwrite=args.overwrite)
    study = Study(args.command, configs, seeds, args.frozen_backbone, args.explainer_steps)
    train_data, test_data = (
        load_split(preset, "train", data_source(args)),
        load_split(preset, "test", data_source(args)),
    )
    started = time.perf_counter()
    rows = run_study(study, base, train_data, test_data, progress=not args.no_progress)
    seconds = time.perf_counter() - started
    mode = "frozen backbone" if args.frozen_backbone else "joint training"
    if joint:
        mode = f"joint training, the main job's recipe ({preset.training.schedule} after {preset.training.warmup_steps} warm-up steps)"
    note = (
        f"{args.command}: preset {preset.name!r}, {mode}, {len(seeds)} seeds, {preset.training.steps} steps"
        f"{f' (+{args.explainer_steps} per explainer)' if args.frozen_backbone else ''}, "
        f"{len(test_data)} test frames; {seconds:.0f} s"
    )
    title = f"{args.command} ({mode}, {len(seeds)} seeds)"
    if args.command == "compare":
        table = write_outputs(rows, args.out, "compare", note=note, run=identity)
        plot_methods(summarize(rows), args.out / "compare.png", title)
    else:
        layer_rows = [values for values in rows if values["method"] != "multihead"]
        table = write_outputs(layer_rows, args.out, "layers", key="layer", note=note, run=identity)
        baseline = summarize([values for values in rows if values["method"] == "multihead"])
        plot_layers(
            summarize(layer_rows, "layer"),
            baseline[0]["map"] if baseline else None,
            args.out / "layers.png",
            title,
        )
    print(f"\n{note}\n\n{table}\n\nwritten to {args.out}")


def command_missing(args: argparse.Namespace) -> None:
    preset = resolve_preset(args)
    base = RunConfig(preset=preset, model=model_config(args), seed=args.seed)
    fractions = sorted(set(args.fractions))
    if any(not 0 <= fraction <= 1 for fraction in fractions):
        raise ValueError(f"--fractions must lie in [0, 1], got {args.fractions}")
    if not 0 <= args.modality_dropout < 1:
        raise ValueError(f"--modality-dropout must be in [0, 1), got {args.modality_dropout}")
    seeds = [args.seed + offset for offset in range(args.seeds)]
    study = AbsenceStudy(
        args.fusion, args.layer, seeds, fractions, args.explainer_steps, args.modality_dropout
    )
    identity = run_identity(args)
    check_record_owner(args.out / "missing.json", identity, overwrite=args.overwrite)
    train_data, test_data = (
        load_split(preset, "train", data_source(args)),
        load_split(preset, "test", data_source(args)),
    )
    started = time.perf_counter()
    rows = run_absence_study(study, base, train_data, test_data, progress=not args.no_progress)
    note = (
        f"missing: preset {preset.name!r}, BEEF[{args.fusion}] on {args.layer}, one frozen driver "
        f"({preset.training.steps} steps), {args.explainer_steps} steps per explainer, modality dropout "
        f"{args.modality_dropout}, {len(seeds)} seeds, {len(test_data)} test frames; test mAP (mean ± std "
        f"over seeds) with the {args.layer} feature absent from a fraction of the test frames; "
        f"{time.perf_counter() - started:.0f} s"
    )
    table = write_absence_outputs(rows, fractions, args.out, note, identity)
    print(f"\n{note}\n\n{table}\n\nwritten to {args.out}")


def command_attention(args: argparse.Namespace) -> None:
    run, model = load_model(checkpoint_path(args))
    preset = resolve_preset(args, run.preset)
    # BEEF's fusion and layer as the model was trained with, else the command line's.
    fusion, layer = (
        (run.model.fusion, run.model.layer) if run.model.method == "beef" else (args.fusion, args.layer)
    )
    seeds = [args.seed + offset for offset in range(args.seeds)]
    study = AttentionStudy(fusion, layer, seeds, args.explainer_steps)
    identity = {"trained": run.to_dict(), "options": run_identity(args)}
    check_record_owner(args.out / "attention.json", identity, overwrite=args.overwrite)
    train_data, test_data = (
        load_split(preset, "train", data_source(args)),
        load_split(preset, "test", data_source(args)),
    )
    started = time.perf_counter()
    result = run_attention_study(study, model, train_data, test_data)
    note = (
        f"attention: BEEF[{fusion}] on {layer}, {layer} pooled by mean and by attention, each explainer "
        f"fitted for {study.steps} steps of {study.batch_size} ({study.schedule}) on the frozen driver of "
        f"{checkpoint_path(args)} (preset {preset.name!r}), {len(seeds)} seeds, {len(test_data)} test "
        f"frames; mean ± std over seeds; {time.perf_counter() - started:.0f} s"
    )
    tables = write_attention_outputs(result, test_data, args.out, note, identity)
    print(f"\n{note}\n\n{tables}\n\nwritten to {args.out}")


def command_explain(args: argparse.Namespace) -> None:
    run, model = load_model(checkpoint_path(args))
    check_checkpoint_owner(
        args.out / CHECKPOINT, run.to_dict(), overwrite=args.overwrite, same_run=current_layout
    )
    preset = resolve_preset(args, run.preset)
    data = load_split(preset, "test", data_source(args))
    indices = data.drive(args.drive)
    if not 0 <= args.start < len(indices):
        raise ValueError(f"--start must be in [0, {len(indices)}) for drive {args.drive}, got {args.start}")
    span = indices[args.start :: 1 if args.gif else args.stride][: args.frames]
    predictions = predict(model, data)
    args.out.mkdir(parents=True, exist_ok=True)
    name = f"explain-drive{args.drive}-frame{args.start}"
    path = args.out / (f"{name}.gif" if args.gif else f"{name}.png")
    (explanation_gif if args.gif else explanation_strip)(data, span, predictions, path)
    for index in span:
        print(f"  frame {index - indices[0]:>3}: {describe_frame(data, int(index), predictions)}")
    print(f"written to {path}")
