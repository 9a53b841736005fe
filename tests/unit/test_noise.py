"""The structured-light depth noise model, component by component."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.dataset_config import NoiseConfig
from datagen.noise import apply_depth_noise, projector_shadow, thin_parts

FX = 577.5
OFF = NoiseConfig(enabled=True, disparity_step=0.0, disparity_sigma=0.0, shift_sigma=0.0, edge_dropout=0.0,
                  missing=0.0, shadow=False, dark_dropout=0.0, specular_dropout=0.0, thin_dropout=0.0)


def _rng(seed=0):
    return np.random.default_rng(seed)


def _steps(h=60, w=80, near=0.8, far=1.6):
    d = np.full((h, w), far, dtype=np.float32)
    d[:, w // 2:] = near
    return d


def test_everything_off_is_the_identity_within_range():
    d = np.linspace(0.3, 5.0, 60 * 80, dtype=np.float32).reshape(60, 80)
    out = apply_depth_noise(d, FX, OFF, _rng())
    assert out.dtype == np.float32 and out.shape == d.shape
    assert np.allclose(out, d, rtol=1e-6)


def test_out_of_range_and_empty_readings_are_missing():
    d = np.array([[0.0, 0.1, 1.0, 7.0]], dtype=np.float32)
    out = apply_depth_noise(d, FX, OFF, _rng())
    assert out.tolist()[0][:2] == [0.0, 0.0] and out[0, 3] == 0.0 and np.isclose(out[0, 2], 1.0)


def test_disparity_is_quantised_to_the_step():
    cfg = dataclasses.replace(OFF, disparity_step=0.125)
    d = np.linspace(0.5, 4.0, 1000, dtype=np.float32).reshape(10, 100)
    out = apply_depth_noise(d, FX, cfg, _rng())
    disp = cfg.baseline * FX / out.astype(np.float64)
    assert np.allclose(disp / 0.125, np.round(disp / 0.125), atol=1e-3)
    # a 1/8 px disparity step is a few mm at 1 m and grows with z^2
    err = np.abs(out - d)
    assert err[d < 1.0].max() < 0.005 and err[d > 3.5].max() > 0.02


def test_disparity_noise_grows_with_the_square_of_depth():
    cfg = dataclasses.replace(OFF, disparity_sigma=0.1)
    near = apply_depth_noise(np.full((100, 100), 1.0, np.float32), FX, cfg, _rng(1))
    far = apply_depth_noise(np.full((100, 100), 3.0, np.float32), FX, cfg, _rng(2))
    ratio = far.std() / near.std()
    assert 7.0 < ratio < 11.0  # (3 / 1)^2 = 9


def test_edge_dropout_only_hits_discontinuities():
    cfg = dataclasses.replace(OFF, edge_dropout=1.0)
    d = _steps()
    out = apply_depth_noise(d, FX, cfg, _rng())
    holes = np.argwhere(out == 0)
    assert len(holes) > 0
    assert set(holes[:, 1].tolist()) <= {39, 40}, "only the two columns at the step lose readings"
    assert np.all(out[:, 40] == 0) and np.all(out[:, 39] == 0)


def test_missing_readings_are_a_random_fraction():
    cfg = dataclasses.replace(OFF, missing=0.1)
    out = apply_depth_noise(np.full((200, 200), 1.0, np.float32), FX, cfg, _rng())
    assert 0.08 < (out == 0).mean() < 0.12


def test_pixel_shifts_move_values_not_make_new_ones():
    cfg = dataclasses.replace(OFF, shift_sigma=1.0)
    d = _steps()
    out = apply_depth_noise(d, FX, cfg, _rng())
    assert set(np.unique(out).tolist()) <= set(np.unique(d).tolist())
    assert (out != d).sum() > 0
    assert np.array_equal(out[:, :30], d[:, :30]), "far from the edge a shift reads the same plane"


def test_the_full_model_is_deterministic_given_the_generator():
    cfg = NoiseConfig(enabled=True)
    d = _steps()
    a = apply_depth_noise(d, FX, cfg, _rng(7))
    assert np.array_equal(a, apply_depth_noise(d, FX, cfg, _rng(7)))
    assert not np.array_equal(a, apply_depth_noise(d, FX, cfg, _rng(8)))
    valid = a > 0
    lit = ~projector_shadow(d, cfg.baseline * FX)
    assert valid[lit].mean() > 0.9 and np.abs(a[valid] - d[valid]).max() < 1.0


def _shadow_loop(depth, bf):
    """The projector's shadow by its definition: pixel x is dark when some pixel x2 > x on its row meets the
    projector's image further left (x2 - bf / z2 < x - bf / z)."""
    h, w = depth.shape
    out = np.zeros((h, w), dtype=bool)
    for r in range(h):
        for x in range(w):
            if depth[r, x] <= 0:
                continue
            u = x - bf / depth[r, x]
            for x2 in range(x + 1, w):
                u2 = x2 - (bf / depth[r, x2] if depth[r, x2] > 0 else 0.0)
                if u2 < u:
                    out[r, x] = True
                    break
    return out


def test_projector_shadow_matches_its_definition_and_falls_left_of_a_nearer_surface():
    rng = _rng(3)
    d = np.full((6, 90), 1.2, np.float32)
    d[:, 50:70] = 0.6  # a nearer box
    d[2, 10:20] = 0.0  # no surface
    d += rng.uniform(0, 0.001, d.shape).astype(np.float32) * (d > 0)  # rough, not steep
    bf = 0.075 * FX
    got = projector_shadow(d, bf)
    assert np.array_equal(got, _shadow_loop(d, bf))
    width = bf * (1 / 0.6 - 1 / 1.2)  # about 36 px of background left of the box
    cols = np.flatnonzero(got[0])
    assert cols.max() == 49 and abs(len(cols) - width) <= 2, (cols, width)
    assert not got[:, 50:].any(), "the box and what lies right of it are lit"
    out = apply_depth_noise(d, FX, dataclasses.replace(OFF, shadow=True), _rng())
    assert np.all(out[got] == 0) and np.allclose(out[~got & (d > 0)], d[~got & (d > 0)], rtol=1e-6)


def test_dark_and_specular_pixels_lose_readings_at_their_rates():
    d = np.full((200, 300), 1.0, np.float32)
    rgb = np.zeros((200, 300, 3), np.uint8)
    rgb[:, 100:200] = 128  # mid grey: always read
    spots = np.zeros((200, 300), bool)
    for y in range(10, 190, 12):  # glints: small white spots on the grey
        for x in range(110, 190, 12):
            spots[y:y + 3, x:x + 3] = True
    rgb[spots] = 255
    rgb[:, 200:] = 255  # a bright wall: no highlight
    cfg = dataclasses.replace(OFF, dark_dropout=0.8, specular_dropout=0.5)
    out = apply_depth_noise(d, FX, cfg, _rng(), rgb=rgb, inst=None)
    assert 0.76 < (out[:, :100] == 0).mean() < 0.84
    assert np.all(out[:, 100:200][~spots[:, 100:200]] > 0)
    assert 0.4 < (out[spots] == 0).mean() < 0.6
    assert np.all(out[:, 215:] > 0), "a bright surface is no highlight"
    assert np.array_equal(apply_depth_noise(d, FX, cfg, _rng()), d), "no colour: no dark surfaces"


def test_thin_parts_lose_readings_and_thick_ones_keep_them():
    inst = np.zeros((60, 80), np.uint8)
    inst[10:50, 10:40] = 1  # a body
    inst[20:40, 46:49] = 1  # a 3 px handle, on two 3 px bridges
    inst[20:23, 40:49] = 1
    inst[37:40, 40:49] = 1
    inst[5:55, 60:62] = 2  # a 2 px edge
    inst[0, :] = 255  # background id
    thin = thin_parts(inst, 5)
    assert thin[20:40, 46:49].all() and thin[5:55, 60:62].all() and thin[20:23, 43:46].all()
    assert not thin[12:48, 12:38].any() and not thin[inst == 0].any() and not thin[0].any()
    d = np.full(inst.shape, 1.0, np.float32)
    out = apply_depth_noise(d, FX, dataclasses.replace(OFF, thin_dropout=1.0, thin_width=5), _rng(), inst=inst)
    assert np.array_equal(out == 0, thin)


def test_bad_inputs_raise_value_errors():
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        apply_depth_noise(np.zeros((2, 2, 1), np.float32), FX, OFF, _rng())
    with pytest.raises(ValueError, match="float"):
        apply_depth_noise(np.zeros((2, 2), np.uint16), FX, OFF, _rng())
    with pytest.raises(ValueError, match="fx"):
        apply_depth_noise(np.zeros((2, 2), np.float32), 0.0, OFF, _rng())
    with pytest.raises(ValueError, match="rgb"):
        apply_depth_noise(np.zeros((2, 2), np.float32), FX, NoiseConfig(), _rng(), rgb=np.zeros((3, 2, 3)))
    with pytest.raises(ValueError, match="inst"):
        apply_depth_noise(np.zeros((2, 2), np.float32), FX, NoiseConfig(), _rng(), inst=np.zeros((2, 3)))


def test_the_artifacts_count_in_a_datasets_content_only_where_the_noise_is_on():
    from datagen.dataset_config import DatasetConfig, SplitConfig, content_dict

    base = DatasetConfig(meshes="m", splits={"train": SplitConfig(frames=1)})
    other = dataclasses.replace(base.noise, shadow=False, thin_width=9)
    assert content_dict(base) == content_dict(dataclasses.replace(base, noise=other))
    assert "shadow" not in content_dict(base)["noise"] and "baseline" in content_dict(base)["noise"]
    on = dataclasses.replace(base, noise=dataclasses.replace(base.noise, enabled=True))
    assert content_dict(on) != content_dict(dataclasses.replace(on, noise=dataclasses.replace(on.noise, shadow=False)))
