"""HDD (Ramanishka et al., CVPR 2018) read as the official BEEF code reads it (``datasets/hdd.py``).

Layout under ``root`` (the dataset's release folders and the split files)::

    EAF_parsing/saved_index.pkl          # {'events_pd': DataFrame(layer, event_type, session_id, start, end)}
    release_2019_07_08/<group>/<session>/camera/center/<video>         # the first file, sorted
    release_2019_07_08/<group>/<session>/general/csv/rtk_pos.csv       # '# unix_timestamp', 'lat', 'lng'
    release_2019_07_08/<group>/<session>/general/csv/turn_signal.csv   # '# unix_timestamp', 'lturn', 'rturn'
    release_2019_07_25/<group>/<session>/camera/center/png_scu_merged.csv  # '#unix_timestamp', 'frame_number'
    release_2019_07_25/<group>/<session>/camera/center/png_timestamp.csv   # column 0: a timestamp per video frame
    train.txt, val.txt, test.txt         # a 12-digit session id 'YYYYMMDDhhmm' per line

As the official preprocessing does: the streams are cropped to their common time span and subsampled to
3 Hz (every ``round(rate / 3)``-th sample); GPS and blinkers are matched to the nearest video timestamp;
a frame takes an event's id when it lies strictly inside the event (start and end, in ms from the video's
start, become 30 fps frame indices, then timestamps through ``png_timestamp.csv``; later events
overwrite earlier ones); cause events 16, 17, 18, 19, 20 and 22 are classes 1-6, every other id is
background. The trajectory is in the ego frame: GPS to UTM with the easting negated, the 6 past and 6
future points relative to the current one, rotated so the previous point lies on the -y axis (y forward,
x to the left); at a drive's start the future is left unrotated and missing points are zeros. Frames are
extracted once with ffmpeg into ``processed/img/<video stem>/`` at the network's size; the image of
video frame ``f`` is ``{f + 1:06d}.jpg``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DatasetError, require_columns
from .frames import extract_frames, read_frame
from .pickled_frame import read_pickled_index
from .samples import DrivingData

__all__ = ["CAUSE_EVENT_IDS", "HDDSession", "ego_trajectories", "load_hdd", "read_split", "subsample_step"]

RELEASE = "release_2019_07_08"
TIMESTAMP_RELEASE = "release_2019_07_25"
CAUSE_EVENT_IDS = (16, 17, 18, 19, 20, 22)
"""HDD event types of the cause layer that are classes 1-6; 21 and the rest are background."""
FPS = 3.0
HORIZON = 6


@dataclass(frozen=True)
class HDDSession:
    session_id: str
    folder: Path
    video: Path
    timestamps: Path


def read_split(root: Path, split: str) -> list[str]:
    path = root / f"{split}.txt"
    if not path.is_file():
        raise DatasetError(path, f"split file not found (HDD's {split} split: one session id per line)")
    ids = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        text = line.strip()
        if not text:
            continue
        if not re.fullmatch(r"\d{12}", text):
            raise DatasetError(
                path, f"line {number}: expected a 12-digit session id YYYYMMDDhhmm, got {text!r}"
            )
        ids.append(text)
    return ids


def find_session(root: Path, session_id: str, split_file: Path) -> HDDSession:
    """The session whose video name holds the id as ``YYYY-MM-DD-hh-mm`` (group ``EAF`` skipped)."""
    key = f"{session_id[:4]}-{session_id[4:6]}-{session_id[6:8]}-{session_id[8:10]}-{session_id[10:12]}"
    for group in sorted((root / RELEASE).glob("*")):
        if group.name == "EAF" or not group.is_dir():
            continue
        for folder in sorted(group.glob("*")):
            videos = sorted((folder / "camera" / "center").glob("*"))
            if videos and key in videos[0].name:
                timestamps = root / TIMESTAMP_RELEASE / group.name / folder.name / "camera" / "center"
                return HDDSession(session_id, folder, videos[0], timestamps)
    raise DatasetError(split_file, f"session {session_id} ({key}) has no video under {root / RELEASE}")


def read_events(root: Path) -> dict[str, np.ndarray]:
    """The cause layer's events: ``session_id``, ``event_type``, ``start`` and ``end`` (ms) arrays."""
    path = root / "EAF_parsing" / "saved_index.pkl"
    if not path.is_file():
        raise DatasetError(path, "annotation index not found")
    frame, others = read_pickled_index(path)  # read without running the pickle: nothing is built
    names = [str(name) for name in frame.names]
    require_columns(path, names, ["layer", "event_type", "session_id", "start", "end"])
    columns = {str(name): values for name, values in frame.columns.items()}
    layers = others.get("inv_layer_ix", {"cause": 1})
    if not isinstance(layers, dict):
        raise DatasetError(
            path, f"'inv_layer_ix' must be a dict of layer name to id, got {type(layers).__name__}"
        )
    cause_layer = layers.get("cause", 1)
    if isinstance(cause_layer, bool) or not isinstance(cause_layer, (int, str)):
        raise DatasetError(
            path,
            f"'inv_layer_ix'['cause'] must be a layer id (a number or a name), got a {type(cause_layer).__name__}",
        )
    cause_names = {"cause", "Cause", str(cause_layer)}
    cause = np.array([str(layer) in cause_names for layer in columns["layer"].tolist()], dtype=bool)
    return {
        "session_id": np.array([str(v) for v in columns["session_id"][cause].tolist()]),
        "event_type": _event_column(path, "event_type", columns["event_type"][cause], np.int64),
        "start": _event_column(path, "start", columns["start"][cause], np.float64),
        "end": _event_column(path, "end", columns["end"][cause], np.float64),
    }


def _event_column(path: Path, name: str, values: np.ndarray, dtype: type) -> np.ndarray:
    """An event column as numbers; a value that is not one is named with its row among the cause events."""
    try:
        converted = np.array([float(v) for v in values.tolist()], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        bad = next(i for i, v in enumerate(values.tolist()) if not _is_number(v))
        raise DatasetError(
            path, f"'events_pd' column {name!r} must be numeric, cause event {bad} holds {values[bad]!r}"
        ) from None
    if not np.isfinite(converted).all() or (dtype is np.int64 and (converted != np.round(converted)).any()):
        bad = int(np.flatnonzero(~np.isfinite(converted) | (converted != np.round(converted)))[0])
        kind = "finite" if dtype is np.float64 else "whole numbers"
        raise DatasetError(
            path, f"'events_pd' column {name!r} must be {kind}, cause event {bad} holds {values[bad]!r}"
        )
    return converted.astype(dtype)


def _is_number(value: object) -> bool:
    try:
        float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return False
    return True


def _read_csv(path: Path, columns: list[str]) -> dict[str, np.ndarray]:
    import pandas as pd

    if not path.is_file():
        raise DatasetError(path, "file not found")
    try:
        table = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        raise DatasetError(path, f"unreadable CSV ({error})") from None
    names = [str(c).strip() for c in table.columns]
    table.columns = names
    require_columns(path, names, columns)
    values = {name: _numeric_column(path, name, table[name]) for name in columns}
    if any(len(v) < 2 for v in values.values()):
        raise DatasetError(path, "needs at least two rows")
    # Rows out of time order would make the streams look disjoint and the nearest-sample matching wrong.
    order = np.argsort(values[columns[0]], kind="stable")
    return {name: column[order] for name, column in values.items()}


def _numeric_column(path: Path, name: str, column: object) -> np.ndarray:
    """A column as float64; an empty or non-numeric cell is named with its row (1 is the first data row)."""
    import pandas as pd

    converted = pd.to_numeric(column, errors="coerce").to_numpy(np.float64)
    bad = np.flatnonzero(~np.isfinite(converted))
    if len(bad):
        raw = column.iloc[bad[0]]  # type: ignore[attr-defined]
        shown = "an empty cell" if pd.isna(raw) else repr(raw)
        raise DatasetError(
            path,
            f"column {name!r} must be numeric: {len(bad)} rows are not, the first row {bad[0] + 1} holds {shown}",
        )
    return converted


def _read_video_times(path: Path) -> np.ndarray:
    """``png_timestamp.csv``: no header, the first column a unix timestamp per 30 fps video frame."""
    import pandas as pd

    if not path.is_file():
        raise DatasetError(path, "file not found")
    try:
        table = pd.read_csv(path, header=None, usecols=[0])
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as error:
        raise DatasetError(path, f"unreadable CSV ({error})") from None
    return _numeric_column(path, "0", table.iloc[:, 0])


def subsample_step(timestamps: np.ndarray, path: Path, fps: float = FPS) -> int:
    """``round(rate / fps)`` for the video stream, its rate estimated from the median interval; a stream
    that is not in unix seconds at about 30 frames/s (10 to 100) is refused."""
    interval = float(np.median(np.diff(timestamps)))
    if not 1 / 100 <= interval <= 1 / 10:
        raise DatasetError(
            path,
            f"expected unix timestamps in seconds at about 30 frames/s, got a median interval of {interval:g}",
        )
    return max(1, round((1.0 / interval) / fps))


def ego_trajectories(xy: np.ndarray) -> np.ndarray:
    """``(n, 13, 2)``: 6 past points, the current one (0, 0), 6 future points, as the official code builds them."""
    n = len(xy)
    out = np.zeros((n, 2 * HORIZON + 1, 2), np.float32)
    for t in range(n):
        past = xy[max(t - HORIZON, 0) : t] - xy[t]
        future = xy[t + 1 : t + 1 + HORIZON] - xy[t]
        if len(past):
            dx, dy = past[-1]
            theta = np.pi / 2 if dx == 0 else np.arctan(dy / dx) + np.pi / 2 + (np.pi if dx < 0 else 0.0)
            rotation = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
            past, future = past @ rotation, future @ rotation
        out[t, HORIZON - len(past) : HORIZON] = past
        out[t, HORIZON + 1 : HORIZON + 1 + len(future)] = future
    return out


def _gps_xy(latitude: np.ndarray, longitude: np.ndarray, path: Path) -> np.ndarray:
    import utm

    # A latitude column that is mostly outside [-90, 90] holds longitudes: refuse it before the official
    # wrap of stray values below -90 would turn it into wrong trajectories.
    if not -90 <= float(np.median(latitude)) <= 90 and -90 <= float(np.median(longitude)) <= 90:
        raise DatasetError(
            path,
            f"'lat' and 'lng' look swapped: 'lat' has a median of {np.median(latitude):.4f}, outside "
            f"[-90, 90], while 'lng' has {np.median(longitude):.4f}",
        )
    latitude = np.where(latitude < -90, np.fmod(latitude, -90), latitude)
    if np.abs(latitude).max() > 84 or np.abs(longitude).max() > 180:
        raise DatasetError(
            path,
            f"latitude/longitude outside the UTM range (|lat| <= 84, |lng| <= 180): lat in "
            f"[{latitude.min():.4f}, {latitude.max():.4f}], lng in [{longitude.min():.4f}, {longitude.max():.4f}]",
        )
    easting, northing, _, _ = utm.from_latlon(latitude, longitude)
    return np.stack([-np.asarray(easting), np.asarray(northing)], axis=1)


def _cause_labels(
    events: dict[str, np.ndarray],
    session: HDDSession,
    frame_times: np.ndarray,
    video_times: np.ndarray,
    index: Path,
) -> np.ndarray:
    labels = np.full(len(frame_times), -1, np.int64)
    rows = np.flatnonzero(events["session_id"] == session.session_id)
    for row in rows:
        first, last = int(events["start"][row] * 0.03), int(events["end"][row] * 0.03)
        if first >= len(video_times) or last < first:
            raise DatasetError(
                index,
                f"session {session.session_id}: event from {events['start'][row]:.0f} to {events['end'][row]:.0f} ms "
                f"lies outside its video of {len(video_times)} frames",
            )
        start, end = video_times[first], video_times[min(last, len(video_times) - 1)]
        labels[(frame_times > start) & (frame_times < end)] = events["event_type"][row]
    classes = np.zeros(len(labels), np.int64)
    for index_class, event in enumerate(CAUSE_EVENT_IDS, 1):
        classes[labels == event] = index_class
    return classes


@dataclass(frozen=True)
class _Session:
    session: HDDSession
    frame_numbers: np.ndarray
    causes: np.ndarray
    blinkers: np.ndarray
    positions: np.ndarray


def _process(root: Path, session: HDDSession, events: dict[str, np.ndarray]) -> _Session:
    csv_dir = session.folder / "general" / "csv"
    gps = _read_csv(csv_dir / "rtk_pos.csv", ["# unix_timestamp", "lat", "lng"])
    turn = _read_csv(csv_dir / "turn_signal.csv", ["# unix_timestamp", "lturn", "rturn"])
    video_csv = session.timestamps / "png_scu_merged.csv"
    video = _read_csv(video_csv, ["#unix_timestamp", "frame_number"])
    step = subsample_step(
        video["#unix_timestamp"], video_csv
    )  # checked before the overlap: it names the unit
    video_times = _read_video_times(session.timestamps / "png_timestamp.csv")
    streams = {
        "gps": gps["# unix_timestamp"],
        "turn": turn["# unix_timestamp"],
        "video": video["#unix_timestamp"],
    }
    start = max(float(times[0]) for times in streams.values())
    end = min(float(times[-1]) for times in streams.values())
    if end <= start:
        raise DatasetError(session.folder, "the video, GPS and turn-signal streams do not overlap in time")
    kept = np.flatnonzero((video["#unix_timestamp"] >= start) & (video["#unix_timestamp"] <= end))
    kept = kept[::step]
    times = video["#unix_timestamp"][kept]

    def nearest(source: np.ndarray) -> np.ndarray:
        position = np.clip(np.searchsorted(source, times), 1, len(source) - 1)
        return np.where(
            np.abs(source[position - 1] - times) <= np.abs(source[position] - times), position - 1, position
        )

    gps_rows, turn_rows = nearest(gps["# unix_timestamp"]), nearest(turn["# unix_timestamp"])
    left, right = turn["lturn"][turn_rows] > 0, turn["rturn"][turn_rows] > 0
    # Both on (hazard lights) announces no turn; the official code has no code for it and would fail.
    blinkers = np.where(left & ~right, 1, np.where(right & ~left, 2, 0)).astype(np.int64)
    positions = _gps_xy(gps["lat"][gps_rows], gps["lng"][gps_rows], csv_dir / "rtk_pos.csv")
    causes = _cause_labels(events, session, times, video_times, root / "EAF_parsing" / "saved_index.pkl")
    return _Session(session, video["frame_number"][kept].astype(np.int64), causes, blinkers, positions)


def load_hdd(
    root: Path, split: str, height: int, width: int, context: int, *, log: Callable[[str], None] = print
) -> DrivingData:
    """Every 3 Hz frame of the split's sessions, as a `DrivingData` the example's commands read."""
    root = Path(root)
    split_file = root / f"{split}.txt"
    events = read_events(root)
    sessions = [
        _process(root, find_session(root, sid, split_file), events) for sid in read_split(root, split)
    ]
    if not sessions:
        raise DatasetError(split_file, "lists no session")
    total = sum(len(s.causes) for s in sessions)
    cache = root / "processed" / f"frames-{split}-{height}x{width}.npy"
    cache.parent.mkdir(parents=True, exist_ok=True)
    frames = np.lib.format.open_memmap(cache, mode="w+", dtype=np.uint8, shape=(total, height, width, 3))
    offset = 0
    for part in sessions:
        folder = root / "processed" / "img" / f"{part.session.video.stem}-{height}x{width}"
        extract_frames(part.session.video, folder, height, width)
        for row, number in enumerate(part.frame_numbers):
            frames[offset + row] = read_frame(folder / f"{number + 1:06d}.jpg", height, width)
        offset += len(part.causes)
        log(f"  HDD {split}: session {part.session.session_id}, {len(part.causes)} frames")
    frames.flush()
    # Relative to each session's start: UTM northings (~4e6 m) would lose their metres in float32.
    positions = np.concatenate([s.positions - s.positions[0] for s in sessions]).astype(np.float32)
    lengths = np.array([len(s.causes) for s in sessions])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    headings, speeds = [], []
    for part in sessions:
        step = np.diff(part.positions, axis=0, prepend=part.positions[:1])
        headings.append(np.unwrap(np.arctan2(step[:, 1], step[:, 0])))
        speeds.append(np.linalg.norm(np.gradient(part.positions, axis=0), axis=1) * FPS)
    return DrivingData(
        frames=np.load(cache, mmap_mode="r"),
        causes=np.concatenate([s.causes for s in sessions]),
        blinkers=np.concatenate([s.blinkers for s in sessions]),
        trajectories=np.concatenate([ego_trajectories(s.positions) for s in sessions]),
        speeds=np.concatenate(speeds).astype(np.float32),
        headings=np.concatenate(headings).astype(np.float32),
        positions=positions,
        drive_index=np.repeat(np.arange(len(sessions)), lengths),
        drive_start=np.repeat(starts, lengths),
        context=context,
    )
