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


def _frayed_loop(depth_m, mask):
    """The frayed-edge rule pixel by pixel (pipelines/data/frayed.py's docstring)."""
    from pipelines.data.frayed import ABS_M, BAND, RADIUS, REL

    h, w = mask.shape
    valid = mask & (depth_m > 0)
    out = np.zeros_like(mask)
    for y, x in zip(*np.nonzero(valid)):
        ys, xs = slice(max(y - BAND, 0), y + BAND + 1), slice(max(x - BAND, 0), x + BAND + 1)
        edge = y < BAND or x < BAND or y >= h - BAND or x >= w - BAND or not valid[ys, xs].all()
        if edge:
            ys, xs = slice(max(y - RADIUS, 0), y + RADIUS + 1), slice(max(x - RADIUS, 0), x + RADIUS + 1)
            ref = np.median(depth_m[ys, xs][valid[ys, xs]])
            out[y, x] = abs(depth_m[y, x] - ref) > max(ABS_M, REL * depth_m[y, x])
    return out


def test_the_frayed_edge_is_the_boundary_whose_depth_lies_off_the_object():
    from datagen.dataset_config import NoiseConfig as NC
    from datagen.noise import apply_depth_noise
    from pipelines.data.frayed import BAND, frayed_edge

    rng = np.random.default_rng(4)
    depth = np.full((60, 80), 1.2, np.float32)
    depth[15:45, 20:60] = 0.7 + 0.002 * rng.random((30, 40)).astype(np.float32)  # a box in front of a wall
    mask = np.zeros((60, 80), bool)
    mask[15:45, 20:60] = True
    noisy = apply_depth_noise(depth, 577.5, NC(shadow=False, dark_dropout=0, specular_dropout=0, thin_dropout=0,
                                               shift_sigma=1.0, edge_dropout=0.0), rng)
    got = frayed_edge(noisy, mask)
    np.testing.assert_array_equal(got, _frayed_loop(noisy, mask))
    band = mask.copy()
    band[15 + BAND:45 - BAND, 20 + BAND:60 - BAND] = False
    behind = band & (noisy > 1.0)  # the edge pixels that read the wall
    assert behind.sum() > 10 and got[behind].all(), "every wall reading near the mask's edge is rejected"
    assert not got[mask & (noisy > 0) & (noisy < 0.8)].any(), "no reading of the box is"
    mm = np.round(noisy * 1000).astype(np.uint16)
    np.testing.assert_array_equal(frayed_edge(mm, mask), _frayed_loop(mm.astype(np.float32) / 1000, mask))
    assert not frayed_edge(depth, mask).any(), "exact depth: nothing frayed"
    with pytest.raises(ValueError, match="same"):
        frayed_edge(depth, mask[:10])


def test_a_backdrop_replaces_the_scene_around_the_object_and_keeps_the_object():
    from pipelines.data.backdrop import dead_leaves, object_mask, swap_backdrop

    a = dead_leaves(64, np.random.default_rng(0))
    assert a.shape == (64, 64, 3) and a.dtype == np.uint8 and len(np.unique(a.reshape(-1, 3), axis=0)) > 10
    assert np.array_equal(a, dead_leaves(64, np.random.default_rng(0)))
    side = 128  # a window of 128 px resized to 64: the object's valid pixels are a 40 x 40 square in it
    rows, cols = np.mgrid[30:70, 50:90]
    inside = object_mask((rows * side + cols).ravel(), side, 64)
    assert inside[15:35, 25:45].all() and not inside[:10].any() and inside.sum() <= 22 * 22
    rgb = np.full((64, 64, 3), 77, np.uint8)
    out = swap_backdrop(rgb, inside, np.random.default_rng(1))
    assert np.array_equal(out[inside], rgb[inside]) and (out[~inside] != 77).any(axis=1).mean() > 0.9
    with pytest.raises(ValueError, match="inside"):
        swap_backdrop(rgb, inside[:10], np.random.default_rng(1))
