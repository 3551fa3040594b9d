"""The HDD loader on a one-session fixture: timestamps, labels, blinkers, trajectories, frames, errors."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from examples.driving.data.errors import DatasetError
from examples.driving.data.frames import require_ffmpeg
from examples.driving.data.hdd import ego_trajectories, load_hdd

from .fixtures import HEIGHT, VIDEO_STEM, WIDTH, assert_error_names, replace_in_file, write_hdd

# Streams overlap from 1000.19 s (the first GPS sample) to 1003.69 s: video frames 6..110 at 30 fps,
# every 10th (30 Hz / 3 Hz): frames 6, 16, ..., 106.
KEPT = np.arange(6, 107, 10)


def _load(root, split="train"):
    return load_hdd(root, split, HEIGHT, WIDTH, context=4, log=lambda _: None)


def test_frames_are_the_3hz_subsample_of_the_common_time_span(tmp_path):
    data = _load(write_hdd(tmp_path))
    assert len(data) == len(KEPT)
    # Frame k's image is file k + 1; its red channel is 2 k.
    np.testing.assert_allclose(data.frames[:, 0, 0, 0], 2 * KEPT, atol=3)
    assert data.frames.shape == (len(KEPT), HEIGHT, WIDTH, 3)
    assert (data.drive_index == 0).all()
    assert (data.drive_start == 0).all()


def test_cause_labels_come_from_the_cause_layer_only(tmp_path):
    data = _load(write_hdd(tmp_path))
    # The red light (event 18, class 3) spans 1000-2500 ms: frames 30-75, strictly inside; event 21 is
    # background; the goal layer's event is ignored.
    expected = np.where((KEPT > 30) & (KEPT < 75), 3, 0)
    np.testing.assert_array_equal(data.causes, expected)


def test_a_later_event_overwrites_an_earlier_one(tmp_path):
    root = write_hdd(tmp_path, events=[(1, 18, 1000.0, 2500.0), (1, 16, 1800.0, 2300.0)])
    data = _load(root)
    expected = np.where((KEPT > 30) & (KEPT < 75), 3, 0)
    expected[(KEPT > 54) & (KEPT < 69)] = 1  # congestion
    np.testing.assert_array_equal(data.causes, expected)


def test_blinkers_are_matched_to_the_nearest_turn_signal_sample(tmp_path):
    data = _load(write_hdd(tmp_path))
    # lturn is on for the 6 Hz samples from 1001.5 to 1002.0 s; frames 46 (1001.53 s) and 56 (1001.87 s)
    # are nearest to those samples.
    expected = np.zeros(len(KEPT), np.int64)
    expected[np.isin(KEPT, [46, 56])] = 1
    np.testing.assert_array_equal(data.blinkers, expected)


def test_trajectories_of_a_straight_drive_point_forward(tmp_path):
    data = _load(write_hdd(tmp_path))
    # A straight drive at a constant speed: past points behind on the -y axis, future ones ahead, no
    # lateral offset; the step between frames is the GPS step (two 6 Hz samples per 3 Hz frame).
    middle = data.trajectories[5]  # 5 past frames and 5 future ones exist: one zero at each end
    step = np.linalg.norm(data.positions[1] - data.positions[0])
    np.testing.assert_allclose(middle[1:12, 0], 0, atol=0.05)
    np.testing.assert_allclose(middle[1:12, 1], (np.arange(1, 12) - 6) * step, atol=0.05)
    assert (middle[[0, 12]] == 0).all()
    assert 1.5 < step < 3.0
    # The first frame has no past: zeros in front, the future unrotated.
    assert (data.trajectories[0, :6] == 0).all()


def test_ego_rotation_puts_a_left_turn_on_positive_x():
    # East for three steps, then north: a left turn, in the loader's (-easting, northing) coordinates.
    east_north = np.array(
        [[0.0, 0.0], [1.0, 0.01], [2.0, 0.02], [3.0, 0.03], [3.2, 1.0], [3.3, 2.0], [3.3, 3.0]]
    )
    trajectory = ego_trajectories(east_north * [-1.0, 1.0])[3]
    np.testing.assert_allclose(trajectory[5], [0, -1], atol=0.02)  # the previous point, behind
    assert trajectory[8, 0] > 1.5  # two steps later, well to the left
    assert (trajectory[10:] == 0).all()  # past the end of the drive: zero padding


@pytest.mark.parametrize(
    ("damage", "named", "message"),
    [
        (lambda root: replace_in_file(next(root.rglob("rtk_pos.csv")), "lat", "latitude"), "rtk_pos.csv", "missing column 'lat'"),
        (lambda root: (root / "train.txt").write_text("2017022710\n"), "train.txt", "line 1: expected a 12-digit session id"),
        (lambda root: (root / "train.txt").write_text("201801011200\n"), "train.txt", "session 201801011200"),
        (lambda root: _corrupt_frame(root, 17), "000017.jpg", "corrupt frame"),
        (lambda root: _milliseconds(root), "png_scu_merged.csv", "expected unix timestamps in seconds at about 30 frames/s"),
        (lambda root: _event_outside(root), "saved_index.pkl", "lies outside its video of 120 frames"),
        (lambda root: (root / "EAF_parsing" / "saved_index.pkl").write_bytes(b"not a pickle"), "saved_index.pkl", "unreadable"),
    ],
)  # fmt: skip
def test_malformed_files_are_named(tmp_path, damage, named, message):
    root = write_hdd(tmp_path)
    damage(root)
    assert_error_names(_load, root, named, message)


def _milliseconds(root):
    path = next(root.rglob("png_scu_merged.csv"))
    lines = path.read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    path.write_text("\n".join([lines[0], *(f"{float(t) * 1000:.3f},{k}" for t, k in rows)]) + "\n")


def _corrupt_frame(root, number):
    (root / "processed" / "img" / f"{VIDEO_STEM}-{HEIGHT}x{WIDTH}" / f"{number:06d}.jpg").write_bytes(
        b"\x00garbage"
    )


def _event_outside(root):
    path = root / "EAF_parsing" / "saved_index.pkl"
    with open(path, "rb") as handle:
        index = pickle.load(handle)
    index["events_pd"].loc[0, "start"] = 10_000.0
    index["events_pd"].loc[0, "end"] = 11_000.0
    with open(path, "wb") as handle:
        pickle.dump(index, handle)


class _Payload:
    """What a crafted annotation index holds: unpickling it calls ``os.system``."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


def test_a_crafted_annotation_index_cannot_run_code(tmp_path):
    root = write_hdd(tmp_path / "hdd")
    marker = tmp_path / "pwned"
    with open(root / "EAF_parsing" / "saved_index.pkl", "wb") as handle:
        pickle.dump({"events_pd": _Payload(marker)}, handle)
    assert_error_names(
        _load, root, "saved_index.pkl", "must be a pandas DataFrame, got a call of posix.system"
    )
    assert not marker.exists(), "the payload ran"


def test_the_annotation_index_must_hold_a_dataframe(tmp_path):
    root = write_hdd(tmp_path)
    with open(root / "EAF_parsing" / "saved_index.pkl", "wb") as handle:
        pickle.dump({"events_pd": [[1, 18, 0.0, 1.0]]}, handle)
    assert_error_names(_load, root, "saved_index.pkl", "'events_pd' must be a pandas DataFrame, got a list")


def _set_cell(path, row, column, value):
    lines = path.read_text().splitlines()
    header = [c.strip() for c in lines[0].split(",")]
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    lines[row] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("value", "message"),
    [("north", "column 'lat' must be numeric: 1 rows are not, the first row 3 holds 'north'"),
     ("", "column 'lat' must be numeric: 1 rows are not, the first row 3 holds an empty cell")],
)  # fmt: skip
def test_a_non_numeric_or_empty_latitude_is_named_with_its_file_and_row(tmp_path, value, message):
    root = write_hdd(tmp_path)
    _set_cell(next(root.rglob("rtk_pos.csv")), 3, "lat", value)
    assert_error_names(_load, root, "rtk_pos.csv", message)


def test_an_empty_png_timestamp_file_is_named(tmp_path):
    root = write_hdd(tmp_path)
    next(root.rglob("png_timestamp.csv")).write_bytes(b"")
    assert_error_names(_load, root, "png_timestamp.csv", "unreadable CSV")


def test_unsorted_turn_signal_rows_are_sorted(tmp_path):
    expected = _load(write_hdd(tmp_path / "sorted"))
    root = write_hdd(tmp_path / "shuffled")
    path = next(root.rglob("turn_signal.csv"))
    header, *rows = path.read_text().splitlines()
    path.write_text("\n".join([header, *reversed(rows)]) + "\n")
    data = _load(root)
    np.testing.assert_array_equal(data.blinkers, expected.blinkers)
    np.testing.assert_array_equal(data.causes, expected.causes)


def test_swapped_latitude_and_longitude_are_refused(tmp_path):
    root = write_hdd(tmp_path)
    replace_in_file(next(root.rglob("rtk_pos.csv")), "# unix_timestamp,lat,lng", "# unix_timestamp,lng,lat")
    assert_error_names(
        _load, root, "rtk_pos.csv", "'lat' and 'lng' look swapped: 'lat' has a median of -122."
    )


def test_frames_are_extracted_with_ffmpeg(tmp_path, ffmpeg):
    data = _load(write_hdd(tmp_path, video=True))
    np.testing.assert_allclose(data.frames[:, 0, 0, 0].astype(float), 2 * KEPT, atol=8)
    assert (tmp_path / "processed" / "img" / f"{VIDEO_STEM}-{HEIGHT}x{WIDTH}" / "000120.jpg").is_file()


def test_missing_ffmpeg_is_named(tmp_path, monkeypatch):
    root = write_hdd(tmp_path)
    import shutil as shutil_module

    monkeypatch.setattr(shutil_module, "which", lambda name: None)
    with pytest.raises(
        DatasetError, match="ffmpeg: the frames are extracted from the raw videos with ffmpeg"
    ):
        require_ffmpeg()
    # With the frames already extracted, ffmpeg is not needed.
    assert len(_load(root)) == len(KEPT)
