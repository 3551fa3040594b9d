"""BDD-X (Kim et al., ECCV 2018) read as the official BEEF scripts read it (``scripts/process_bddx.py``).

Layout under ``root`` (Kim's release)::

    BDD-X-Annotations_v1.csv     # 'Input.Video' and 'Answer.{k}start/end/action/justification', k = 1..15
    videos/<vidName>.mov         # 30 fps
    info/<vidName>.json          # {'locations': [{timestamp (ms), latitude, longitude, course, speed, ...}]}
    train.txt, val.txt, test.txt # '<video_id>_<vidName>' per line, as the BDD-X-dataset repository ships them

As the official processing: every third video frame is kept (10 Hz) at the network's size; the ~1 Hz
logs are aligned to the frames by linear interpolation over ``linspace`` positions; the acceleration is
the gradient of the logged speed; the course change is the unwrapped course (compass degrees, which grow
to the right, where the synthetic world's headings grow to the left) minus its exponential smoothing run
backwards (alpha 0.01 at 10 Hz); the goal direction is the signed angle from the heading
to the last logged position. Annotations ``k = 1..14`` are read (as the official script), sentences over
20 words are dropped in every split, and a segment attends the frames from one second before it to one
second after it, every fifth one (2 Hz), twenty equally spaced when there are more.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.errors import DatasetError, require_columns
from ..data.frames import extract_frames, read_frame
from ..data.samples import DrivingData
from .controls import Controls, course_change
from .data import SLOTS, CaptionSegments, attended_slots
from .grammar import MAX_WORDS
from .vocabulary import tokenize

__all__ = ["ANNOTATIONS", "BDDXSplit", "load_bddx", "read_split"]

ANNOTATIONS = "BDD-X-Annotations_v1.csv"
FPS = 10.0
ANSWERS = range(1, 15)
ANSWER_FIELDS = ("start", "end", "action", "justification")
STRIDE = 5  # 10 Hz frames kept for attention: 2 Hz


@dataclass(frozen=True)
class BDDXSplit:
    data: DrivingData
    controls: Controls
    segments: CaptionSegments


def read_split(root: Path, split: str) -> list[tuple[int, str]]:
    path = root / f"{split}.txt"
    if not path.is_file():
        raise DatasetError(
            path, f"split file not found (BDD-X's {split} split: '<video_id>_<vidName>' per line)"
        )
    entries = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        text = line.strip()
        if not text:
            continue
        video_id, _, name = text.partition("_")
        if not video_id.isdigit() or not name:
            raise DatasetError(path, f"line {number}: expected '<video_id>_<vidName>', got {text!r}")
        entries.append((int(video_id), name))
    return entries


def _annotations(root: Path) -> dict[str, list[tuple[float, float, str, str]]]:
    """Per video name: ``(start s, end s, action, justification)`` of each non-empty answer."""
    import pandas as pd

    path = root / ANNOTATIONS
    if not path.is_file():
        raise DatasetError(path, "annotation file not found")
    table = pd.read_csv(path, dtype=str, keep_default_na=False)
    columns = [str(c) for c in table.columns]
    require_columns(
        path,
        columns,
        [
            "Input.Video",
            *(f"Answer.1{field}" for field in ANSWER_FIELDS),
        ],
    )
    out: dict[str, list[tuple[float, float, str, str]]] = {}
    for row_number, row in enumerate(table.itertuples(index=False), 2):
        values = dict(zip(columns, row))
        name = Path(values["Input.Video"]).stem
        for k in ANSWERS:
            fields = [values.get(f"Answer.{k}{field}", "") for field in ANSWER_FIELDS]
            if not all(str(field).strip() for field in fields):
                continue
            try:
                start, end = float(fields[0]), float(fields[1])
            except ValueError:
                raise DatasetError(
                    path, f"row {row_number}, answer {k}: start/end must be seconds, got {fields[:2]}"
                ) from None
            out.setdefault(name, []).append((start, end, fields[2].strip(), fields[3].strip()))
    return out


def _log(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise DatasetError(path, "log not found")
    try:
        locations = json.loads(path.read_text())["locations"]
        values = {
            key: np.array([float(item[key]) for item in locations])
            for key in ("timestamp", "latitude", "longitude", "course", "speed")
        }
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise DatasetError(
            path, f"expected {{'locations': [{{timestamp, latitude, longitude, course, speed}}]}} ({error})"
        ) from None
    if len(values["timestamp"]) < 2:
        raise DatasetError(path, "needs at least two logged locations")
    for key, column in values.items():
        bad = np.flatnonzero(~np.isfinite(column))
        if len(bad):
            raise DatasetError(
                path,
                f"{len(bad)} of {len(column)} locations have a non-finite {key!r} (the first is location "
                f"{bad[0]}: {column[bad[0]]}); the controls would be NaN",
            )
    return values


def _aligned(values: np.ndarray, frames: int) -> np.ndarray:
    """A ~1 Hz log stretched over ``frames`` frames, as the official linspace alignment."""
    return np.interp(np.linspace(0, len(values) - 1, frames), np.arange(len(values)), values)


def _controls(log: dict[str, np.ndarray], frames: int) -> tuple[Controls, np.ndarray, np.ndarray, np.ndarray]:
    import utm

    course = np.degrees(np.unwrap(np.radians(log["course"])))
    speed = _aligned(log["speed"], frames)
    easting, northing, _, _ = utm.from_latlon(log["latitude"], log["longitude"])
    xy = np.stack([_aligned(np.asarray(easting), frames), _aligned(np.asarray(northing), frames)], axis=1)
    heading = np.radians(90.0 - _aligned(course, frames))  # compass course to counter-clockwise radians
    to_goal = xy[-1] - xy
    goal = np.degrees(np.angle(np.exp(1j * (heading - np.arctan2(to_goal[:, 1], to_goal[:, 0])))))
    goal[np.linalg.norm(to_goal, axis=1) < 1.0] = 0.0
    controls = Controls(
        acceleration=_aligned(np.gradient(log["speed"]), frames).astype(np.float32),
        # The official course change: the compass course minus its backward smoothing.
        course=course_change(np.radians(_aligned(course, frames)), FPS),
        speed=speed.astype(np.float32),
        goal=goal.astype(np.float32),
    )
    return controls, speed.astype(np.float32), heading.astype(np.float32), xy.astype(np.float32)


def load_bddx(
    root: Path, split: str, height: int, width: int, context: int, *, log: Callable[[str], None] = print
) -> BDDXSplit:
    """The split's videos at 10 Hz, their controls and their annotated segments."""
    root = Path(root)
    annotations = _annotations(root)
    entries = read_split(root, split)
    if not entries:
        raise DatasetError(root / f"{split}.txt", "lists no video")
    frames_list, controls_list, pieces, rows = [], [], [], []
    offset = 0
    for drive, (video_id, name) in enumerate(entries):
        folder = root / "processed" / "img" / f"{video_id}_{name}-{height}x{width}"
        count = extract_frames(root / "videos" / f"{name}.mov", folder, height, width, every=3)
        frames_list.append(
            np.stack([read_frame(folder / f"{i:06d}.jpg", height, width) for i in range(1, count + 1)])
        )
        controls, speed, heading, xy = _controls(_log(root / "info" / f"{name}.json"), count)
        controls_list.append(controls)
        pieces.append((speed, heading, xy, count))
        duration = count / FPS
        for number, (start, end, action, why) in enumerate(annotations.get(name, []), 1):
            if not (0 <= start <= end <= duration + 1.0):
                raise DatasetError(
                    root / ANNOTATIONS,
                    f"video {name}, answer {number}: segment {start:g}-{end:g} s lies outside the video ({duration:.1f} s)",
                )
            if len(tokenize(action)) > MAX_WORDS or len(tokenize(why)) > MAX_WORDS:
                continue
            first, last = round(start * FPS), min(max(round(end * FPS), round(start * FPS) + 1), count)
            rows.append((drive, offset, offset + first, offset + last, offset + count, action, why))
        log(f"  BDD-X {split}: {video_id}_{name}, {count} frames")
        offset += count
    lengths = np.array([p[3] for p in pieces])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    total = int(lengths.sum())
    data = DrivingData(
        frames=np.concatenate(frames_list),
        causes=np.zeros(total, np.int64),
        blinkers=np.zeros(total, np.int64),
        trajectories=np.zeros((total, 13, 2), np.float32),
        speeds=np.concatenate([p[0] for p in pieces]),
        headings=np.concatenate([p[1] for p in pieces]),
        positions=np.concatenate([p[2] for p in pieces]),
        drive_index=np.repeat(np.arange(len(entries)), lengths),
        drive_start=np.repeat(starts, lengths),
        context=context,
    )
    controls = Controls(
        **{
            f: np.concatenate([getattr(c, f) for c in controls_list])
            for f in ("acceleration", "course", "speed", "goal")
        }
    )
    slots = [attended_slots(a, b, first, end, FPS, stride=STRIDE) for _, first, a, b, end, _, _ in rows]
    segments = CaptionSegments(
        drive=np.array([r[0] for r in rows], np.int64),
        start=np.array([r[2] for r in rows], np.int64),
        stop=np.array([r[3] for r in rows], np.int64),
        slots=np.stack([s for s, _ in slots]) if rows else np.zeros((0, SLOTS), np.int64),
        mask=np.stack([m for _, m in slots]) if rows else np.zeros((0, SLOTS), np.float32),
        actions=tuple(r[5] for r in rows),
        justifications=tuple(r[6] for r in rows),
    )
    return BDDXSplit(data, controls, segments)
