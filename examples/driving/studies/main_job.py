"""The main job (``demo``): the cause task from its data to its scores, in the paper's two phases.

1. The data: the train and test splits of the source (rendered, or read from HDD) at the preset's frames.
2. Joint training of the driver and its explainer (`training.loop.train`), checkpointed in ``out``.
3. The explainer phase (`headline.fit_on_frozen_driver`): BEEF and the paper's baselines, each fitted on
   the frozen driver's outputs; the main method's explainer replaces the jointly trained one in the
   checkpoint. ``--method driver`` has no explainer and skips it.
4. The scores on the test drives, the side-by-side table and a few explained frames, in ``results.json``.

The command line parses the options into a `MainJob` and prints what `run_main_job` returns.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..data.samples import DrivingData, describe
from ..evaluation.drawings import describe_frame
from ..evaluation.scoring import predict, score
from ..training.files import write_json_atomically
from ..training.loop import CHECKPOINT, RunConfig, current_layout, store_model, train
from ..training.run_folder import check_checkpoint_owner
from ..training.source import DataSource, load_split
from ..world.labels import CAUSES
from .features import EXPLAINER_STEPS, explainer_attention
from .headline import Headline, fit_on_frozen_driver

__all__ = ["MAIN_JOB_SCHEDULE", "MainJob", "MainJobResult", "example_frames", "run_main_job"]

# The main job's schedule (docs/driving.md, "The main job's recipe"): over seeds 0, 1 and 2, with a
# constant rate the explainer fitted after joint training reached 81.38, 88.23 and 76.12; warmed up and
# decayed to 0, 83.08, 84.27 and 79.44. The other commands keep the preset's constant rate, which their
# tables were measured with.
MAIN_JOB_SCHEDULE = {"warmup_steps": 50, "schedule": "cosine"}


@dataclass(frozen=True)
class MainJob:
    """One run of the main job: what it trains (``run``), on what (``source``), and where it writes."""

    run: RunConfig
    source: DataSource = field(default_factory=DataSource)
    out: Path = Path("runs/demo")
    explainer_steps: int = EXPLAINER_STEPS
    overwrite: bool = False
    progress: bool = True
    explainer_schedule: str = "cosine"


@dataclass(frozen=True)
class MainJobResult:
    """What the main job measured: the test split, the predictions on it, its scores (``results.json``'s
    ``test``), the explainer phase (``None`` for ``--method driver``) and the explained frames."""

    test_data: DrivingData
    predictions: dict[str, np.ndarray]
    scores: dict[str, Any]
    headline: Headline | None
    explained: list[tuple[int, int, str]]


def run_main_job(job: MainJob, log: Callable[[str], None] = print) -> MainJobResult:
    """Train, fit the explainers, score and write ``checkpoint.pt`` and ``results.json`` in ``job.out``
    (refusing, before any work, a folder that holds another run's checkpoint)."""
    started = time.perf_counter()
    run, preset = job.run, job.run.preset
    check_checkpoint_owner(
        job.out / CHECKPOINT, run.to_dict(), overwrite=job.overwrite, same_run=current_layout
    )
    train_data, test_data = load_split(preset, "train", job.source), load_split(preset, "test", job.source)
    log(describe(train_data, "train"))
    log(describe(test_data, "test"))
    log(f"data ready in {time.perf_counter() - started:.0f} s")
    trained = train(run, train_data, job.out, resume=False, progress=job.progress)
    log(f"joint training done in {time.perf_counter() - started:.0f} s")
    headline = None
    if trained.model.explainer is None:  # --method driver: nothing to explain
        predictions = predict(trained.model, test_data, progress=job.progress)
    else:
        headline = fit_on_frozen_driver(
            trained.model, preset.backbone, train_data, test_data, seed=run.seed, steps=job.explainer_steps,
            schedule=job.explainer_schedule, log=log,
        )  # fmt: skip
        log(f"explainer phase done in {time.perf_counter() - started:.0f} s")
        trained.model.explainer = headline.main.explainer
        store_model(job.out / CHECKPOINT, trained.model)
        predictions = {
            "trajectories": headline.test_features.outputs["trajectory"].numpy(),
            "probabilities": headline.main.probabilities,
        }
        attention = explainer_attention(headline.main.explainer, headline.test_features)
        if attention is not None:
            predictions["attention"] = attention
    scores = score(test_data, predictions)
    if headline is not None:
        scores["joint_map"] = headline.joint_map
        scores["explainer_phase"] = {"steps": headline.steps, "batch_size": headline.batch_size}
        scores["side_by_side"] = {
            item.config.label: {"map": item.map, "ap": item.ap} for item in headline.fitted
        }
    explained = []
    for index in example_frames(test_data):
        drive, frame = int(test_data.drive_index[index]), index - int(test_data.drive_start[index])
        explained.append((drive, frame, describe_frame(test_data, index, predictions)))
    scores["seconds"] = time.perf_counter() - started
    write_json_atomically(job.out / "results.json", {"config": run.to_dict(), "test": scores})
    return MainJobResult(test_data, predictions, scores, headline, explained)


def example_frames(data: DrivingData, count: int = 7) -> list[int]:
    """The middle frame of one annotated span of each cause, and a background frame with a blinker on."""
    chosen = []
    for cause in range(1, len(CAUSES)):
        frames = np.flatnonzero(data.causes == cause)
        if len(frames):
            chosen.append(int(frames[len(frames) // 2]))
    blinking = np.flatnonzero((data.causes == 0) & (data.blinkers > 0))
    if len(blinking):
        chosen.append(int(blinking[len(blinking) // 2]))
    return chosen[:count]
