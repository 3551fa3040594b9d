"""The synthetic world: determinism, labels consistent with the ego's motion, class balance, splits."""

from __future__ import annotations

import numpy as np
import pytest

from examples.driving.data.samples import MEAN, STD, describe, drive_seed, generate_split
from examples.driving.world.episodes import EPISODES
from examples.driving.world.labels import (
    CAUSES,
    CONGESTION,
    CROSSING_PEDESTRIAN,
    CROSSING_VEHICLE,
    LEFT_BLINKER,
    NO_DETAIL,
    PARKED_VEHICLE,
    RED_LIGHT,
    RIGHT_BLINKER,
    SIDES,
    STOP_SIGN,
)
from examples.driving.world.render import CAMERA_HEIGHT, Camera, Sprite, draw_sprite, sprite_box
from examples.driving.world.scenario import build_timeline
from examples.driving.world.simulate import WorldConfig, simulate_drive
from examples.driving.world.timeline import CAR_COLORS, ScenarioRates, Timeline, car_color, car_paint

WORLD = WorldConfig(drive_seconds=120.0)
EPISODE_CAUSES = {
    "congestion": CONGESTION,
    "crossing_vehicle": CROSSING_VEHICLE,
    "parked_vehicle": PARKED_VEHICLE,
    "crossing_pedestrian": CROSSING_PEDESTRIAN,
}


@pytest.fixture(scope="module")
def drives():
    return [simulate_drive(WORLD, np.random.SeedSequence(7, spawn_key=(0, i))) for i in range(3)]


def spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def test_same_seed_same_drive_and_other_seed_other_drive():
    first, again = simulate_drive(WORLD, 3), simulate_drive(WORLD, 3)
    other = simulate_drive(WORLD, 4)
    for name in ("frames", "causes", "blinkers", "trajectories", "speeds"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert not np.array_equal(first.frames, other.frames)


def test_shapes_dtypes_and_hdd_rate(drives):
    drive = drives[0]
    frames = int(WORLD.drive_seconds * 3)
    assert drive.frames.shape == (frames, WORLD.height, WORLD.width, 3)
    assert drive.frames.dtype == np.uint8
    assert drive.trajectories.shape == (frames, 13, 2)
    assert set(np.unique(drive.causes)) <= set(range(len(CAUSES)))
    assert set(np.unique(drive.blinkers)) <= {0, 1, 2}


def test_trajectory_is_in_the_ego_frame_and_matches_the_speeds(drives):
    for drive in drives:
        np.testing.assert_allclose(drive.trajectories[:, 6], 0.0, atol=1e-4)
        # The step to the next frame is as long as the distance driven in 1/3 s (trapezoid of the speeds).
        step = np.linalg.norm(drive.trajectories[:-1, 7], axis=-1)
        driven = (drive.speeds[:-1] + drive.speeds[1:]) / 2 / 3
        np.testing.assert_allclose(step, driven, atol=0.35)
        # Consecutive frames agree: frame t's next point is as far as frame t+1's previous point.
        np.testing.assert_allclose(step, np.linalg.norm(drive.trajectories[1:, 5], axis=-1), atol=1e-3)
        # Forward is +y: with the ego moving, future points are ahead and past points behind.
        moving = drive.speeds > 3.0
        assert (drive.trajectories[moving, 12, 1] > 0).all()
        assert (drive.trajectories[moving, 0, 1] < 0).all()


def test_each_cause_shows_in_the_ego_motion(drives):
    stops = {CONGESTION, STOP_SIGN, RED_LIGHT, CROSSING_PEDESTRIAN}
    seen = set()
    for drive in drives:
        for cause in range(1, len(CAUSES)):
            for start, stop in spans(drive.causes == cause):
                seen.add(cause)
                if cause in stops:
                    assert drive.speeds[start:stop].min() < 0.5, (CAUSES[cause], start)
                if cause == PARKED_VEHICLE:
                    # The ego swerves: it is well off its lane's centre at some point of the span.
                    lateral = np.abs(drive.trajectories[start:stop, :, 0]).max()
                    assert lateral > 1.5, (start, lateral)
    assert seen == set(range(1, len(CAUSES)))


def test_blinker_announces_a_turn_the_same_way(drives):
    checked = 0
    for drive in drives:
        for state, sign in ((LEFT_BLINKER, 1.0), (RIGHT_BLINKER, -1.0)):
            for start, stop in spans(drive.blinkers == state):
                # Within the blinking span, the ego ends up heading sideways: a 90° turn to that side.
                final = drive.trajectories[start:stop, 12]
                assert (sign * final[:, 0]).max() > 3.0, (state, start)
                checked += 1
    assert checked >= 2


def test_background_is_the_majority_and_every_cause_is_present(preset):
    data = generate_split(preset.world.config(), "train", 6, preset.world.context)
    frequencies = data.class_frequencies()
    assert frequencies[0] > 0.5
    assert frequencies[0] == frequencies.max()
    assert (frequencies[1:] > 0.02).all(), describe(data, "train")


def test_splits_come_from_disjoint_seeds(preset, train_data, test_data):
    train_seeds = {tuple(drive_seed(0, "train", i).generate_state(2)) for i in range(50)}
    test_seeds = {tuple(drive_seed(0, "test", i).generate_state(2)) for i in range(50)}
    assert not train_seeds & test_seeds
    assert not np.array_equal(train_data.frames[:100], test_data.frames[:100])
    with pytest.raises(ValueError, match="split must be one of"):
        drive_seed(0, "holdout", 0)


def test_cache_round_trip(tmp_path, preset):
    first = generate_split(preset.world.config(), "val", 1, preset.world.context, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("val-*.npz"))) == 1
    again = generate_split(preset.world.config(), "val", 1, preset.world.context, cache_dir=tmp_path)
    np.testing.assert_array_equal(first.frames, again.frames)
    np.testing.assert_array_equal(first.trajectories, again.trajectories)
    np.testing.assert_array_equal(first.subject_colors, again.subject_colors)
    np.testing.assert_array_equal(first.subject_sides, again.subject_sides)


def test_rendering_in_two_processes_gives_the_same_split(train_data, preset):
    # Each drive is drawn from its own seed: rendered by two processes, the split is the one rendered here.
    rendered = generate_split(
        preset.world.config(), "train", preset.training.train_drives, preset.world.context, workers=2
    )
    for name in ("frames", "trajectories", "causes", "blinkers", "drive_index", "subject_colors"):
        np.testing.assert_array_equal(getattr(rendered, name), getattr(train_data, name), err_msg=name)


def test_windows_are_zero_padded_at_a_drive_start(train_data, preset):
    second_drive = int(train_data.drive(1)[0])
    batch = train_data.batch([second_drive, second_drive + preset.world.context])
    frames = batch["frames"]
    assert frames.shape == (2, 3, preset.world.context + 1, preset.world.height, preset.world.width)
    # The first sample of drive 1 has no past: all but its last frame are zero, not drive 0's frames.
    assert frames[0, :, :-1].abs().max() == 0
    assert frames[0, :, -1].abs().max() > 0
    assert (frames[1].abs().amax(dim=(0, 2, 3)) > 0).all()
    assert batch["trajectory"].shape == (2, 13, 2)
    assert batch["cause"].dtype.is_floating_point is False


def test_batch_frames_are_each_pixel_normalised_and_masked_before_a_drive_start(train_data):
    indices = [3, int(train_data.drive(1)[0]) + 1, len(train_data) - 1]
    frames = train_data.batch(indices)["frames"]
    context = train_data.context
    for row, sample in enumerate(indices):
        for step in range(context + 1):
            # Brute force: the frame ``context - step`` before the sample, zero where it is another drive's.
            index = sample - context + step
            same_drive = index >= 0 and train_data.drive_index[index] == train_data.drive_index[sample]
            pixel = train_data.frames[max(index, 0)].astype(np.float64) / 255.0  # (height, width, 3)
            expected = (pixel - MEAN.astype(np.float64)) / STD.astype(np.float64) * float(same_drive)
            # float32 arithmetic on values below 5 in magnitude: a few units of its 1.2e-7 epsilon.
            np.testing.assert_allclose(
                frames[row, :, step].numpy(), expected.transpose(2, 0, 1), rtol=0, atol=2e-6
            )


def test_bad_world_settings_are_refused():
    with pytest.raises(ValueError, match="at least 8x8"):
        WorldConfig(height=4, width=64)
    with pytest.raises(ValueError, match="fps must divide"):
        WorldConfig(fps=7.0)


@pytest.mark.parametrize(
    "episode", ["congestion", "crossing_vehicle", "parked_vehicle", "crossing_pedestrian"]
)
def test_a_reaction_records_the_paint_and_side_of_its_subject(episode):
    for seed in range(6):
        timeline = Timeline(cruise_speed=10.0, rng=np.random.default_rng(seed))
        timeline.segment(2.0)
        EPISODES[episode](timeline, ScenarioRates(turn_rate=0.0))
        (start, stop, paint, side), subject = timeline.subjects[-1], timeline.objects[-1]
        labels = timeline.arrays()["label"]
        assert set(labels[start:stop].tolist()) == {EPISODE_CAUSES[episode]}  # over the reaction's frames
        if subject.kind == "car":
            # The object's colour is its paint times a brightness factor in [0.85, 1.1].
            ratio = np.asarray(subject.color) / CAR_COLORS[paint]
            assert np.ptp(ratio) < 1e-9
            assert 0.85 <= ratio[0] <= 1.1
        else:
            assert paint == NO_DETAIL
        if episode.startswith("crossing"):
            first = subject.offset[subject.start] if np.ndim(subject.offset) else subject.offset
            assert SIDES[side] == ("left" if first > 0 else "right")
        else:
            assert side == NO_DETAIL
        arrays = timeline.arrays()
        assert (arrays["subject_color"][start:stop] == paint).all()
        assert (arrays["subject_color"][:start] == NO_DETAIL).all()


def test_naming_the_paint_draws_what_choosing_the_colour_drew():
    # Recording a car's paint must not change any drive: car_paint consumes car_color's draws.
    first, second = np.random.default_rng(3), np.random.default_rng(3)
    assert car_paint(first)[0] == car_color(second)
    assert first.random() == second.random()


def test_every_cause_label_is_about_exactly_one_object():
    for seed in range(8):
        timeline = build_timeline(300.0, 10.0, ScenarioRates(), np.random.default_rng(seed))
        labels = timeline.arrays()["label"]
        covering = np.zeros(len(labels), np.int64)
        for obj in timeline.objects:
            if obj.explains is not None:
                covering[obj.explains[0] : obj.explains[1]] += 1
        np.testing.assert_array_equal(covering, (labels > 0).astype(np.int64))


def test_a_sprite_box_is_its_projection_and_holds_what_is_painted():
    camera = Camera(36, 64)
    car = Sprite("car", lateral=1.0, forward=12.0, width=1.8, color=(0.8, 0.1, 0.1))
    # By hand, the pinhole model: the body spans 0.2 m to 1.45 m above the ground, 1.8 m wide.
    focal, (cy, cx) = 32 / np.tan(np.deg2rad(35.0)), camera.center
    u, scale = cx - 1.0 * focal / 12.0, focal / 12.0
    expected = (
        cy + (CAMERA_HEIGHT - 1.45) * scale,
        cy + (CAMERA_HEIGHT - 0.2) * scale,
        u - 0.9 * scale,
        u + 0.9 * scale,
    )
    np.testing.assert_allclose(sprite_box(camera, car), expected, rtol=1e-12)
    rng = np.random.default_rng(0)
    kinds = ("car", "pedestrian", "stop_sign", "traffic_light")
    for _ in range(40):
        sprite = Sprite(
            str(rng.choice(kinds)),
            float(rng.uniform(-12, 12)),
            float(rng.uniform(1.5, 60)),
            2.0,
            (1.0, 1.0, 1.0),
        )
        image = np.zeros((36, 64, 3))
        draw_sprite(image, camera, sprite)
        painted = np.argwhere(image.sum(-1) > 0)
        box = sprite_box(camera, sprite)
        if box is None:
            assert len(painted) == 0
            continue
        top, bottom, left, right = box
        assert 0 <= top < bottom <= 36
        assert 0 <= left < right <= 64
        # The painted pixels are the pixels the box touches (the parts' union is not a rectangle).
        assert painted[:, 0].min() == int(np.floor(top))
        assert painted[:, 0].max() == int(np.ceil(bottom)) - 1
        assert painted[:, 1].min() == int(np.floor(left))
        assert painted[:, 1].max() == int(np.ceil(right)) - 1
    assert sprite_box(camera, Sprite("car", 0.0, 95.0, 1.8, (1, 1, 1))) is None  # beyond the far plane
    assert sprite_box(camera, Sprite("car", 30.0, 5.0, 1.8, (1, 1, 1))) is None  # off to the left


def test_a_drive_records_the_box_of_each_frame_s_cause(drives):
    for drive in drives:
        in_view = np.isfinite(drive.cause_boxes).all(-1)
        assert (np.isnan(drive.cause_boxes).all(-1) | in_view).all()
        assert not in_view[drive.causes == 0].any()  # no cause, no box
        assert in_view[drive.causes > 0].mean() > 0.5  # most causes are in view
        top, bottom, left, right = drive.cause_boxes[in_view].T
        assert (top >= 0).all()
        assert (top < bottom).all()
        assert (bottom <= 36).all()
        assert (left >= 0).all()
        assert (left < right).all()
        assert (right <= 64).all()
