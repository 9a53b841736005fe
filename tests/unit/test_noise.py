"""The structured-light depth noise model, component by component."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.dataset_config import NoiseConfig
from datagen.noise import apply_depth_noise

FX = 577.5
OFF = NoiseConfig(enabled=True, disparity_step=0.0, disparity_sigma=0.0, shift_sigma=0.0, edge_dropout=0.0,
                  missing=0.0)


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
    assert valid.mean() > 0.9 and np.abs(a[valid] - d[valid]).max() < 1.0


def test_bad_inputs_raise_value_errors():
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        apply_depth_noise(np.zeros((2, 2, 1), np.float32), FX, OFF, _rng())
    with pytest.raises(ValueError, match="float"):
        apply_depth_noise(np.zeros((2, 2), np.uint16), FX, OFF, _rng())
    with pytest.raises(ValueError, match="fx"):
        apply_depth_noise(np.zeros((2, 2), np.float32), 0.0, OFF, _rng())
