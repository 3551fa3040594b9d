"""The BDD-X loader on a one-video fixture: 10 Hz frames, aligned logs, captions, slots, errors."""

from __future__ import annotations

import numpy as np
import pytest

from examples.driving.captions.bddx import load_bddx
from examples.driving.captions.data import SLOTS

from .fixtures import BDDX_FRAMES, BDDX_NAME, HEIGHT, WIDTH, assert_error_names, replace_in_file, write_bddx


def _load(root, split="train"):
    return load_bddx(root, split, HEIGHT, WIDTH, context=4, log=lambda _: None)


def test_frames_and_the_logs_aligned_to_them(tmp_path):
    loaded = _load(write_bddx(tmp_path))
    assert loaded.data.frames.shape == (BDDX_FRAMES, HEIGHT, WIDTH, 3)
    np.testing.assert_allclose(loaded.data.frames[:, 0, 0, 0], 2 * np.arange(BDDX_FRAMES), atol=3)
    # The 5 logged speeds stretched over the 40 frames by linear interpolation on linspace positions.
    positions = np.linspace(0, 4, BDDX_FRAMES)
    np.testing.assert_allclose(
        loaded.controls.speed, np.interp(positions, np.arange(5), [2, 4, 8, 8, 6]), rtol=1e-6
    )
    # The acceleration is the gradient of the logged speed, aligned the same way.
    np.testing.assert_allclose(
        loaded.controls.acceleration, np.interp(positions, np.arange(5), [2, 3, 2, -1, -2]), rtol=1e-6
    )
    # The compass course grows 10 degrees a second (a right turn): the backward smoothing, weighted to the
    # future, is ahead of it, so the change is negative, and 0 at the last frame.
    assert (loaded.controls.course[:-1] < 0).all()
    assert loaded.controls.course[-1] == pytest.approx(0.0, abs=1e-4)
    assert (loaded.data.drive_index == 0).all()


def test_captions_their_frames_and_the_word_limit(tmp_path):
    segments = _load(write_bddx(tmp_path)).segments
    # The second answer's justification has 22 words: dropped, as the preprocessing does in every split.
    assert segments.justifications == ("because the light is red",)
    assert segments.actions == ("The car slows down",)
    assert (segments.start[0], segments.stop[0]) == (10, 20)
    # One second around the segment (frames 0-29), every fifth frame (2 Hz): 6 frames, left-padded.
    assert segments.mask[0].tolist() == [0.0] * (SLOTS - 6) + [1.0] * 6
    assert segments.slots[0, -6:].tolist() == [0, 5, 10, 15, 20, 25]


@pytest.mark.parametrize(
    ("damage", "named", "message"),
    [
        (lambda root: replace_in_file(root / "BDD-X-Annotations_v1.csv", "Input.Video", "Video"), "BDD-X-Annotations_v1.csv", "missing column 'Input.Video'"),
        (lambda root: write_bddx(root, answers=[("1", "9", "The car stops", "because a car is parked")]), "BDD-X-Annotations_v1.csv", "segment 1-9 s lies outside the video (4.0 s)"),
        (lambda root: write_bddx(root, answers=[("one", "2", "The car stops", "because")]), "BDD-X-Annotations_v1.csv", "start/end must be seconds"),
        (lambda root: (root / "info" / f"{BDDX_NAME}.json").write_text("{not json"), f"{BDDX_NAME}.json", "expected {'locations'"),
        (lambda root: (root / "train.txt").write_text("x_name\n"), "train.txt", "line 1: expected '<video_id>_<vidName>'"),
        (lambda root: _corrupt(root), "000007.jpg", "corrupt frame"),
    ],
)  # fmt: skip
def test_malformed_files_are_named(tmp_path, damage, named, message):
    root = write_bddx(tmp_path)
    damage(root)
    assert_error_names(_load, root, named, message)


def test_nan_speeds_are_refused_with_their_count(tmp_path):
    import json

    root = write_bddx(tmp_path)
    path = root / "info" / f"{BDDX_NAME}.json"
    log = json.loads(path.read_text())
    for index in (1, 3):
        log["locations"][index]["speed"] = float("nan")
    path.write_text(json.dumps(log))  # json writes NaN, as a logger of non-finite speeds does
    assert_error_names(
        _load,
        root,
        f"{BDDX_NAME}.json",
        "2 of 5 locations have a non-finite 'speed' (the first is location 1",
    )


def _corrupt(root):
    (root / "processed" / "img" / f"1_{BDDX_NAME}-{HEIGHT}x{WIDTH}" / "000007.jpg").write_bytes(b"\x00")


def test_frames_are_extracted_at_10_hz_with_ffmpeg(tmp_path, ffmpeg):
    loaded = _load(write_bddx(tmp_path, video=True))
    # Every third of the 120 video frames: frames 0, 3, 6, ...
    assert len(loaded.data) == BDDX_FRAMES
    np.testing.assert_allclose(
        loaded.data.frames[:, 0, 0, 0].astype(float), 2 * 3 * np.arange(BDDX_FRAMES), atol=8
    )
