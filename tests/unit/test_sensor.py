"""The training samples' sensor looks: a frame's sensor copy is the datagen model's, keyed by the frame; the
colour effects keep a crop's shape and change it within bounds."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.dataset_config import NoiseConfig
from pipelines.data.frames import Frame, FrameSource
from pipelines.data.sensor import camera_colour, frame_generator, sensor_frame, takes_sensor


def _frame(rng):
    depth = np.full((48, 64), 900, np.uint16)
    depth[10:30, 20:40] = 600
    mask = np.full((48, 64), 255, np.uint8)
    mask[10:30, 20:40] = 1
    rgb = rng.integers(40, 200, (48, 64, 3)).astype(np.uint8)
    return Frame(rgb, depth, mask, np.zeros((48, 64, 3), np.float32), {})


def test_a_frames_sensor_copy_is_keyed_by_the_seed_and_the_frame():
    f = _frame(np.random.default_rng(0))
    a = sensor_frame(f, 577.5, NoiseConfig(), 0, "train/00000/0000")
    assert a.depth.dtype == np.uint16 and a.depth.shape == f.depth.shape
    assert np.array_equal(a.depth, sensor_frame(f, 577.5, NoiseConfig(), 0, "train/00000/0000").depth)
    assert not np.array_equal(a.depth, sensor_frame(f, 577.5, NoiseConfig(), 1, "train/00000/0000").depth)
    assert not np.array_equal(a.depth, sensor_frame(f, 577.5, NoiseConfig(), 0, "train/00000/0001").depth)
    assert a.rgb is f.rgb and a.mask is f.mask, "only the depth changes"
    shadow = (a.depth[10:30, :20] == 0).mean()
    assert shadow > 0.2, "the box's shadow falls on the background left of it"
    assert frame_generator(0, "x").random() != frame_generator(0, "y").random()


def test_camera_colour_keeps_the_crop_and_changes_it_within_bounds():
    rng = np.random.default_rng(0)
    crop = rng.integers(0, 256, (64, 64, 3)).astype(np.uint8)
    smooth = np.full((64, 64, 3), 128, np.uint8)
    for seed in range(20):
        out = camera_colour(smooth, np.random.default_rng(seed))
        assert out.shape == smooth.shape and out.dtype == np.uint8
        assert 20 < out.mean() < 240
    a = camera_colour(crop, np.random.default_rng(1))
    assert np.array_equal(a, camera_colour(crop, np.random.default_rng(1)))
    assert not np.array_equal(a, crop)
    with pytest.raises(ValueError, match="uint8"):
        camera_colour(crop.astype(np.float32), rng)


def test_real_sources_keep_their_own_sensor():
    def src(name):
        return FrameSource(name, None, (), {}, {}, (1.0, 1.0, 0.0, 0.0))
    assert takes_sensor(src("synthetic:train")) and takes_sensor(src("camera:train"))
    assert not takes_sensor(src("real:train"))
