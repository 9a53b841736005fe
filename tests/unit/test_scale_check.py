"""The depth scale check: its vectorised cost against a loop over the formula, and its contract."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.pose.scale_check import (
    COVERAGE_WEIGHT,
    RIM_PX,
    UNEXPLAINED_FRACTION,
    VIOLATION_TOLERANCE,
    FrameDepth,
    check_scale,
    scale_costs,
)
from pipelines.pose.umeyama_ransac import PoseEstimate, similarity_matrix

K = (500.0, 500.0, 32.0, 24.0)
SCENE_K = (500.0, 500.0, 160.0, 120.0)


def _reference_costs(placed_unit, center, observed, depth, ks, scale, margin):
    """The module docstring's cost, one k, one point at a time."""
    fx, fy, cx, cy = K
    out = []
    for k in ks:
        seen = violated = 0
        for p in placed_unit:
            x, y, z = center + k * p
            if z <= 0:
                continue
            u, v = round(x * fx / z + cx), round(y * fy / z + cy)
            if not (0 <= u < depth.shape[1] and 0 <= v < depth.shape[0]):
                continue
            # the nearest valid depth within RIM_PX pixels (the window clipped at the image's edges)
            window = depth[max(v - RIM_PX, 0):v + RIM_PX + 1, max(u - RIM_PX, 0):u + RIM_PX + 1]
            if not (window > 0).any():
                continue
            seen += 1
            violated += window[window > 0].min() / 1000.0 > z + margin
        far = 0
        for q in observed:
            d = min(np.linalg.norm(q - center - k * p) for p in placed_unit)
            far += d > UNEXPLAINED_FRACTION * k * scale
        out.append(max(violated / max(seen, 1) - VIOLATION_TOLERANCE, 0) + COVERAGE_WEIGHT * far / len(observed))
    return np.array(out)


def test_costs_match_the_loop_reference() -> None:
    rng = np.random.default_rng(3)
    depth = rng.integers(600, 900, (48, 64)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0  # holes
    placed_unit = rng.normal(0, 0.05, (60, 3))
    center = np.array([0.01, -0.02, 0.7])
    observed = center + rng.normal(0, 0.04, (40, 3))
    ks = np.array([0.3, 0.8, 1.0, 1.2, 3.0])
    got = scale_costs(placed_unit, center, observed, FrameDepth.from_mm(depth, K), ks, 0.2, margin=0.05)
    np.testing.assert_allclose(got, _reference_costs(placed_unit, center, observed, depth, ks, 0.2, 0.05),
                               rtol=0, atol=1e-12)


def _flat_scene(s_true: float):
    """A cube of diagonal s_true on a wall 10 cm behind it; the camera sees the cube's front face."""
    h, w = 240, 320
    depth = np.full((h, w), 900, np.uint16)  # the wall at 0.9 m
    side = s_true / np.sqrt(3)
    t = np.array([0.0, 0.0, 0.8])
    g = np.linspace(-0.5, 0.5, 9) / np.sqrt(3)  # the NOCS cube of unit diagonal
    model = np.array([[x, y, z] for x in g for y in g for z in g if max(abs(x), abs(y), abs(z)) >= g[-1] - 1e-9])
    fx, fy, cx, cy = SCENE_K
    front = model[np.isclose(model[:, 2], g[0])]  # the face towards the camera (smaller z)
    pts = t + s_true * front
    zf = t[2] - side / 2
    r0, r1 = (np.array([-side / 2, side / 2]) * fy / zf + cy).round().astype(int)
    c0, c1 = (np.array([-side / 2, side / 2]) * fx / zf + cx).round().astype(int)
    depth[r0:r1 + 1, c0:c1 + 1] = round(zf * 1000)
    return depth, model, front, pts, t


def test_a_collapsed_estimate_is_pulled_back_and_a_true_one_kept() -> None:
    s_true = 0.2
    depth, model, front, pts, t = _flat_scene(s_true)
    choose = np.arange(len(pts))
    true = PoseEstimate(similarity_matrix(s_true, np.eye(3), t), s_true, np.ones(3), True)
    frame = FrameDepth.from_mm(depth, SCENE_K)
    kept = check_scale(true, front, pts, choose, model, frame)
    assert kept.scale == pytest.approx(s_true)
    np.testing.assert_allclose(kept.sRT, true.sRT, atol=1e-12)
    # NOCS collapsed to 40 %: Umeyama's scale is 2.5 x and its centre is the observed face's
    nocs = 0.4 * front
    big = PoseEstimate(similarity_matrix(2.5 * s_true, np.eye(3), pts.mean(0) - 2.5 * s_true * nocs.mean(0)),
                       2.5 * s_true, np.ones(3), True)
    fixed = check_scale(big, nocs, pts, choose, model, frame)
    assert 0.75 * s_true < fixed.scale < 1.33 * s_true
    np.testing.assert_allclose(fixed.sRT[:3, :3] / fixed.scale, np.eye(3), atol=1e-12)


def test_failed_estimates_pass_through_and_bad_shapes_raise() -> None:
    depth, model, front, pts, t = _flat_scene(0.2)
    failed = PoseEstimate(np.eye(4), 1.0, np.ones(3), False)
    frame = FrameDepth.from_mm(depth, K)
    assert check_scale(failed, front, pts, np.arange(len(pts)), model, frame) is failed
    with pytest.raises(ValueError, match=r"must agree"):
        check_scale(failed, front, pts[:-1], np.arange(len(pts)), model, frame)
    with pytest.raises(ValueError, match=r"depth \(H, W\)"):
        FrameDepth.from_mm(depth[None], K)
    with pytest.raises(ValueError, match="positive scale factors"):
        scale_costs(model, t, pts, frame, np.array([0.0, 1.0]), 0.2)
    with pytest.raises(ValueError, match=r"model \(Nc, 3\)"):
        check_scale(failed, front, pts, np.arange(len(pts)), model[:, :2], frame)


def test_scale_grid_keeps_to_the_bounds() -> None:
    from pipelines.pose.scale_check import K_GRID, STEP, scale_grid

    assert scale_grid(None, 0.3) is K_GRID
    d = 0.3  # Umeyama's box diagonal
    for bounds in [(0.2, 0.35), (0.02, 0.05), (0.5, 2.0), (0.301, 0.302)]:
        ks = scale_grid(bounds, d)
        assert len(ks) >= 1
        assert np.all(ks * d >= bounds[0] * (1 - 1e-12)) and np.all(ks * d <= bounds[1] * (1 + 1e-12)), bounds
        if len(ks) > 1:  # 4 % steps from end to end, k = 1 on the lattice
            np.testing.assert_allclose(np.diff(np.log(ks)), STEP)
            np.testing.assert_allclose(np.log(ks) / STEP, np.round(np.log(ks) / STEP), atol=1e-9)
            assert ks.min() * d < bounds[0] * np.exp(STEP) and ks.max() * d > bounds[1] / np.exp(STEP)
    assert 1.0 in scale_grid((0.2, 0.35), d)
    assert scale_grid((0.301, 0.302), d) == pytest.approx([0.301 / 0.3])  # narrower than a step: nearest 1
    with pytest.raises(ValueError, match="bounds"):
        scale_grid((0.3, 0.2), d)
    with pytest.raises(ValueError, match="diagonal"):
        scale_grid((0.2, 0.3), 0.0)


def test_choose_scale_takes_the_typical_size_only_where_the_depth_cannot_decide() -> None:
    from pipelines.pose.scale_check import FLAT_COST, NO_FIT_COST, choose_scale

    ks = np.exp(0.04 * np.arange(-10, 11))
    fits = np.abs(np.log(ks / ks[3]))  # a clear minimum at ks[3]
    assert choose_scale(ks, fits) == ks[3] and choose_scale(ks, fits, typical=ks[15]) == ks[3]
    flat = np.full(len(ks), 0.3)
    assert choose_scale(ks, flat) == 1.0  # ties: k = 1
    assert choose_scale(ks, flat + 0.5 * FLAT_COST * np.linspace(0, 1, len(ks)), typical=ks[15] * 1.01) == ks[15]
    no_fit = NO_FIT_COST + 0.1 + fits
    assert choose_scale(ks, no_fit) == ks[3] and choose_scale(ks, no_fit, typical=ks[18]) == ks[18]


def test_size_bounds_hold_where_the_depth_says_nothing() -> None:
    s_true = 0.2
    depth, model, front, pts, t = _flat_scene(s_true)
    face = depth < 900
    depth[~face] = 0  # no depth but the cube's face: no scale violates free space
    frame = FrameDepth.from_mm(depth, SCENE_K)
    choose = np.arange(len(pts))
    nocs = 0.2 * front  # collapsed to 20 %: Umeyama's scale 5 x
    big = PoseEstimate(similarity_matrix(5 * s_true, np.eye(3), pts.mean(0) - 5 * s_true * nocs.mean(0)),
                       5 * s_true, np.ones(3), True)
    free = check_scale(big, nocs, pts, choose, model, frame)
    assert free.scale > 1.5 * s_true  # the cost alone cannot tell: the smallest |log k| of K_GRID wins
    diag = s_true * np.sqrt(3)  # est.size is ones(3): the box diagonal is sqrt(3) s
    bounds = (0.6 * diag, 1.5 * diag)
    held = check_scale(big, nocs, pts, choose, model, frame, size_bounds=bounds)
    assert bounds[0] <= held.scale * np.sqrt(3) <= bounds[1] * (1 + 1e-12)
    np.testing.assert_allclose(held.sRT[:3, :3] / held.scale, np.eye(3), atol=1e-12)
    # with the wall behind it the depth decides within the bounds: the true pose is kept, the 5 x one undone
    depth, *_ = _flat_scene(s_true)
    frame = FrameDepth.from_mm(depth, SCENE_K)
    true = PoseEstimate(similarity_matrix(s_true, np.eye(3), t), s_true, np.ones(3), True)
    assert check_scale(true, front, pts, choose, model, frame, size_bounds=bounds).scale == pytest.approx(s_true)
    fixed = check_scale(big, nocs, pts, choose, model, frame, size_bounds=(0.5 * diag, 2 * diag))
    assert 0.75 * s_true < fixed.scale < 1.33 * s_true


def test_unexplained_fraction_equals_a_lookup_of_every_point_at_every_k() -> None:
    """The scale grid's 4 % steps let most points be decided without a lookup; the fractions are the same as
    those of every point looked up at every k (points near and far from the model, crossing the threshold)."""
    from scipy.spatial import cKDTree

    from pipelines.pose.scale_check import K_GRID, _unexplained

    rng = np.random.default_rng(4)
    model = rng.normal(0, 0.05, (200, 3))
    offsets = np.concatenate([model[rng.integers(0, 200, 150)] * rng.uniform(0.3, 1.2, (150, 1)),
                              rng.normal(0, 0.08, (50, 3))])
    for far in (0.002, 0.01, 0.03):
        for ks in (K_GRID, K_GRID[::-1], np.array([0.5]), np.exp(0.001 * np.arange(30))):
            got = _unexplained(model, offsets, ks, far)
            d, _ = cKDTree(model).query((offsets[None] / ks[:, None, None]).reshape(-1, 3))
            want = (d.reshape(len(ks), -1) > far).mean(1)
            np.testing.assert_array_equal(got, want)
            assert 0 < want.mean() < 1 or len(ks) == 1
