"""Tiny HDD and BDD-X folders written in exactly their releases' layouts, with known contents.

Frame ``k`` of every video is a flat colour whose red channel is ``2 k`` (green 128, blue 64), so a test
can tell which frame a loader read. ``pre_extract`` writes the extracted JPEG frames where the loaders
look for them, so only the tests of ffmpeg itself need it.
"""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
from pathlib import Path

import numpy as np

HEIGHT, WIDTH = 36, 64
SESSION = "201702271017"
VIDEO_STEM = "2017-02-27-10-17-38_new_0.75"
GROUP = "2017_02_27_ITS1"
VIDEO_FRAMES = 120  # 4 s at 30 fps
START = 1000.0


def frame_image(k: int) -> np.ndarray:
    image = np.empty((HEIGHT, WIDTH, 3), np.uint8)
    image[..., 0], image[..., 1], image[..., 2] = (2 * k) % 256, 128, 64
    return image


def write_frames(folder: Path, count: int, first: int = 0) -> None:
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    for index in range(count):
        Image.fromarray(frame_image(first + index)).save(folder / f"{index + 1:06d}.jpg", quality=95)


def encode_video(path: Path, count: int, fps: int = 30) -> None:
    """A real video of ``count`` frames (for the ffmpeg tests)."""
    from PIL import Image

    frames = path.parent / f"{path.stem}-png"
    frames.mkdir(parents=True, exist_ok=True)
    for index in range(count):
        Image.fromarray(frame_image(index)).save(frames / f"{index + 1:06d}.png")
    subprocess.run(
        ["ffmpeg", "-loglevel", "error", "-y", "-framerate", str(fps), "-i", str(frames / "%06d.png"),
         "-c:v", "mjpeg", "-q:v", "1", "-pix_fmt", "yuvj444p", str(path)],
        check=True,
    )  # fmt: skip
    shutil.rmtree(frames)


def replace_in_file(path: Path, old: str, new: str) -> None:
    """Damage a fixture file: its first ``old`` becomes ``new``."""
    path.write_text(path.read_text().replace(old, new, 1))


def assert_error_names(load: object, root: Path, named: str, message: str) -> None:
    """``load(root)`` raises a DatasetError with ``message`` about the file called ``named``."""
    import re

    import pytest

    from examples.driving.data.errors import DatasetError

    with pytest.raises(DatasetError, match=re.escape(message)) as caught:
        load(root)  # type: ignore[operator]
    assert caught.value.path.name == named


def _csv(path: Path, header: str | None, rows: list[tuple[float, ...]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [] if header is None else [header]
    lines += [
        ",".join(f"{value:.6f}" if isinstance(value, float) else str(value) for value in row) for row in rows
    ]
    path.write_text("\n".join(lines) + "\n")


def gps_track(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Latitudes and longitudes of a drive north-east at constant speed (about 1 m per 1/6 s)."""
    step = np.arange(count)
    return 37.39 + step * 6.0e-6, -122.05 + step * 7.5e-6


def write_hdd(
    root: Path, *, video: bool = False, events: list[tuple[int, int, float, float]] | None = None
) -> Path:
    """One session, 4 s long. ``events``: ``(layer, event_type, start ms, end ms)``."""
    import pandas as pd

    session = root / "release_2019_07_08" / GROUP / SESSION
    video_path = session / "camera" / "center" / f"{VIDEO_STEM}.mp4"
    video_path.parent.mkdir(parents=True, exist_ok=True)
    if video:
        encode_video(video_path, VIDEO_FRAMES)
    else:
        video_path.write_bytes(b"")
        write_frames(root / "processed" / "img" / f"{VIDEO_STEM}-{HEIGHT}x{WIDTH}", VIDEO_FRAMES)
    latitude, longitude = gps_track(22)
    gps_times = START + 0.19 + np.arange(22) / 6
    _csv(session / "general" / "csv" / "rtk_pos.csv", "# unix_timestamp,lat,lng",
         [(float(t), float(a), float(o)) for t, a, o in zip(gps_times, latitude, longitude)])  # fmt: skip
    turn_times = START + np.arange(24) / 6
    left = ((turn_times >= START + 1.5) & (turn_times <= START + 2.0)).astype(int)
    _csv(session / "general" / "csv" / "turn_signal.csv", "# unix_timestamp,lturn,rturn",
         [(float(t), int(lt), 0) for t, lt in zip(turn_times, left)])  # fmt: skip
    stamps = root / "release_2019_07_25" / GROUP / SESSION / "camera" / "center"
    video_times = START + np.arange(VIDEO_FRAMES) / 30
    _csv(
        stamps / "png_scu_merged.csv",
        "#unix_timestamp,frame_number",
        [(float(t), k) for k, t in enumerate(video_times)],
    )
    _csv(stamps / "png_timestamp.csv", None, [(float(t), k, 0) for k, t in enumerate(video_times)])
    events = (
        events
        if events is not None
        else [(1, 18, 1000.0, 2500.0), (1, 21, 3000.0, 3600.0), (0, 3, 0.0, 4000.0)]
    )
    table = pd.DataFrame(events, columns=["layer", "event_type", "start", "end"])
    table["session_id"] = SESSION
    index = {
        "events_pd": table,
        "event_type_ix": {18: "red light", 21: "yellow light"},
        "inv_layer_ix": {"goal": 0, "cause": 1},
    }
    (root / "EAF_parsing").mkdir(parents=True, exist_ok=True)
    with open(root / "EAF_parsing" / "saved_index.pkl", "wb") as handle:
        pickle.dump(index, handle)
    for split in ("train", "val", "test"):
        (root / f"{split}.txt").write_text(f"{SESSION}\n")
    return root


BDDX_NAME = "06d501fd-a9ffc960"
BDDX_FRAMES = 40  # 4 s at 10 Hz


def write_bddx(
    root: Path, *, video: bool = False, answers: list[tuple[str, str, str, str]] | None = None
) -> Path:
    """One 4-second video. ``answers``: ``(start s, end s, action, justification)``."""
    answers = (
        answers
        if answers is not None
        else [
            ("1", "2", "The car slows down", "because the light is red"),
            ("2", "3", "The car stops", "because " + "very " * 20 + "long"),
        ]
    )
    columns = ["Input.Video"] + [
        f"Answer.{k}{f}" for k in range(1, 16) for f in ("start", "end", "action", "justification")
    ]
    row = [f"https://s3.amazonaws.com/bddx/{BDDX_NAME}.mov"] + [""] * (len(columns) - 1)
    for k, answer in enumerate(answers):
        row[1 + 4 * k : 5 + 4 * k] = answer
    import csv

    root.mkdir(parents=True, exist_ok=True)
    with open(root / "BDD-X-Annotations_v1.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerow(row)
    (root / "videos").mkdir(exist_ok=True)
    if video:
        encode_video(root / "videos" / f"{BDDX_NAME}.mov", 3 * BDDX_FRAMES)
    else:
        (root / "videos" / f"{BDDX_NAME}.mov").write_bytes(b"")
        write_frames(root / "processed" / "img" / f"1_{BDDX_NAME}-{HEIGHT}x{WIDTH}", BDDX_FRAMES)
    latitude, longitude = gps_track(5)
    locations = [
        {"timestamp": 1000 * i, "latitude": float(latitude[i] * 10 - 9 * 37.39), "longitude": float(longitude[i]),
         "course": 10.0 * i, "speed": [2.0, 4.0, 8.0, 8.0, 6.0][i], "accuracy": 5.0}
        for i in range(5)
    ]  # fmt: skip
    (root / "info").mkdir(exist_ok=True)
    (root / "info" / f"{BDDX_NAME}.json").write_text(json.dumps({"locations": locations}))
    for split in ("train", "val", "test"):
        (root / f"{split}.txt").write_text(f"1_{BDDX_NAME}\n")
    return root
