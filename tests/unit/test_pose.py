"""Umeyama and SPD's RANSAC (pipelines.pose.umeyama_ransac): exact recovery, reflections, outliers, the
32-point rule."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipelines.data.size_prior import model_size
from pipelines.pose.umeyama_ransac import (
    MIN_POINTS,
    ransac_umeyama,
    recover_pose,
    similarity_matrix,
    umeyama,
    umeyama_batched,
)


def _similarity(seed: int = 1) -> tuple[float, np.ndarray, np.ndarray]:
    r = Rotation.random(random_state=seed).as_matrix()
    return 0.23, r, np.array([0.07, -0.04, 0.85])


def _angle_deg(r1: np.ndarray, r2: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r1 @ r2.T) - 1) / 2, -1, 1))))


def _observed(n: int = 1024, outliers: float = 0.3, noise: float = 0.002, seed: int = 0):
    rng = np.random.default_rng(seed)
    s, r, t = _similarity()
    nocs = rng.uniform(-0.5, 0.5, (n, 3)) * [0.6, 1.0, 0.4]
    pts = s * nocs @ r.T + t + rng.normal(0, noise, (n, 3))
    bad = rng.random(n) < outliers
    pts[bad] += rng.normal(0, 0.08, (bad.sum(), 3))
    return nocs, pts, (s, r, t)


def test_umeyama_recovers_exact_similarity() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    s, r, t = _similarity()
    fit = umeyama(x, s * x @ r.T + t)
    assert fit.scale == pytest.approx(s, abs=1e-12)
    np.testing.assert_allclose(fit.rotation, r, atol=1e-12)
    np.testing.assert_allclose(fit.translation, t, atol=1e-12)


def test_umeyama_planar_source_needs_the_reflection_fix() -> None:
    # a planar source leaves the third singular value 0, so U and V alone may encode a reflection
    rng = np.random.default_rng(3)
    x = np.c_[rng.normal(size=(40, 2)), np.zeros(40)]
    flips = 0
    for seed in range(10):
        s, r, t = _similarity(seed)
        y = s * x @ r.T + t
        u, _, vt = np.linalg.svd((y - y.mean(0)).T @ (x - x.mean(0)))
        flips += np.linalg.det(u) * np.linalg.det(vt) < 0
        fit = umeyama(x, y)
        assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(fit.rotation, r, atol=1e-9)
        assert fit.scale == pytest.approx(s, rel=1e-9)
    assert flips > 0  # the fix was exercised


def test_umeyama_mirrored_target_gives_a_proper_rotation_and_trace_ds_scale() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(size=(60, 3)) * [3.0, 2.0, 1.0]
    y = x * [1.0, 1.0, -1.0]  # a pure reflection: no rotation fits exactly
    fit = umeyama(x, y)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(fit.rotation @ fit.rotation.T, np.eye(3), atol=1e-12)
    xc, yc = x - x.mean(0), y - y.mean(0)
    u, d, vt = np.linalg.svd(yc.T @ xc / len(x))
    assert np.linalg.det(u) * np.linalg.det(vt) < 0
    expected = (d[0] + d[1] - d[2]) / (xc**2).sum(1).mean()
    assert fit.scale == pytest.approx(expected)
    # the best proper fit beats the unfixed (reflection) scale and rotation in nothing but properness
    assert fit.scale < d.sum() / (xc**2).sum(1).mean()


def test_umeyama_batched_equals_single() -> None:
    rng = np.random.default_rng(5)
    xs, ys = rng.normal(size=(7, 9, 3)), rng.normal(size=(7, 9, 3))
    s, r, t = umeyama_batched(xs, ys)
    for k in range(7):
        fit = umeyama(xs[k], ys[k])
        assert s[k] == pytest.approx(fit.scale)
        np.testing.assert_allclose(r[k], fit.rotation, atol=1e-12)
        np.testing.assert_allclose(t[k], fit.translation, atol=1e-12)


def test_umeyama_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        umeyama(np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="same shape"):
        umeyama(np.zeros((5, 3)), np.zeros((6, 3)))
    with pytest.raises(ValueError, match="zero variance"):
        umeyama(np.ones((5, 3)), np.zeros((5, 3)))


def test_ransac_with_noise_and_outliers() -> None:
    nocs, pts, (s, r, t) = _observed()
    res = ransac_umeyama(nocs, pts, np.random.default_rng(0))
    assert res.ok and 0.6 < res.inlier_ratio < 0.85
    assert res.scale == pytest.approx(s, rel=0.01)
    assert _angle_deg(res.rotation, r) < 1.0
    assert np.linalg.norm(res.translation - t) < 0.003


def _reference_ransac(source: np.ndarray, target: np.ndarray, samples: np.ndarray):
    """The sequential loop, written from the spec, one hypothesis at a time."""
    n = len(source)
    diameter = 2 * max(np.linalg.norm(p - source.mean(0)) for p in source)
    best_ratio, best_idx, iters = 0.0, None, len(samples)
    for i, idx in enumerate(samples):
        try:
            fit = umeyama(source[idx], target[idx])
        except ValueError:
            inliers = np.zeros(n, dtype=bool)
        else:
            pred = fit.scale * source @ fit.rotation.T + fit.translation
            inliers = np.linalg.norm(target - pred, axis=1) < fit.scale * diameter / 10
        if inliers.sum() / n > best_ratio:
            best_ratio, best_idx = inliers.sum() / n, inliers
        if 1 - (1 - best_ratio**5) ** i > 0.99:
            iters = i + 1
            break
    if best_ratio < 0.1:
        return None, best_ratio, iters
    return umeyama(source[best_idx], target[best_idx]), best_ratio, iters


@pytest.mark.parametrize("outliers", [0.3, 0.85])
def test_ransac_matches_sequential_reference_for_any_batch(outliers: float) -> None:
    nocs, pts, _ = _observed(n=300, outliers=outliers, seed=2)
    samples = np.random.default_rng(7).integers(0, len(nocs), size=(128, 5))
    ref, ratio, iters = _reference_ransac(nocs, pts, samples)
    for batch in (1, 16, 128):
        res = ransac_umeyama(nocs, pts, np.random.default_rng(7), batch=batch)
        assert res.iterations == iters and res.inlier_ratio == pytest.approx(ratio)
        assert res.ok == (ref is not None)
        if ref is not None:
            assert res.scale == pytest.approx(ref.scale, rel=1e-12)
            np.testing.assert_allclose(res.rotation, ref.rotation, atol=1e-10)


def test_ransac_gives_up_on_pure_noise() -> None:
    rng = np.random.default_rng(1)
    nocs = rng.uniform(-0.5, 0.5, (500, 3))
    pts = rng.uniform(-5, 5, (500, 3))
    res = ransac_umeyama(nocs, pts, np.random.default_rng(0))
    assert not res.ok and res.inlier_ratio < 0.1 and res.iterations == 128
    np.testing.assert_array_equal(res.rotation, np.eye(3))
    assert res.scale == 1.0 and not res.inliers.any()


def test_recover_pose_drops_duplicates_and_recovers() -> None:
    nocs, pts, (s, r, t) = _observed(n=600, outliers=0.0)
    model = np.random.default_rng(0).uniform(-0.3, 0.3, (1024, 3))
    choose = np.arange(600)
    wrap = np.r_[np.arange(600), np.arange(424)]  # wrap-padded to 1024
    est = recover_pose(nocs[wrap], pts[wrap], choose[wrap], model, np.random.default_rng(0))
    assert est.ok
    np.testing.assert_allclose(est.sRT[:3, :3], s * r, atol=2e-3)
    np.testing.assert_allclose(est.sRT[:3, 3], t, atol=2e-3)
    np.testing.assert_array_equal(est.sRT[3], [0, 0, 0, 1])
    assert est.scale == pytest.approx(s, rel=0.01)
    np.testing.assert_allclose(est.size, 2 * np.abs(model).max(0))


def test_recover_pose_fewer_than_32_unique_points_is_identity() -> None:
    nocs, pts, _ = _observed(n=1024, outliers=0.0)
    choose = np.arange(1024) % (MIN_POINTS - 1)  # 1024 rows, 31 distinct pixels
    model = np.array([[0.1, -0.2, 0.3], [-0.05, 0.1, -0.1]])
    est = recover_pose(nocs, pts, choose, model, np.random.default_rng(0))
    assert not est.ok and est.scale == 1.0
    np.testing.assert_array_equal(est.sRT, np.eye(4))
    np.testing.assert_allclose(est.size, [0.2, 0.4, 0.6])


def test_pose_helpers_validate() -> None:
    with pytest.raises(ValueError, match="must agree"):
        recover_pose(np.zeros((10, 3)), np.zeros((10, 3)), np.arange(9), np.zeros((4, 3)), np.random.default_rng())
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        similarity_matrix(1.0, np.eye(4), np.zeros(3))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        model_size(np.zeros(3))
    with pytest.raises(ValueError, match="at least 3"):
        ransac_umeyama(np.zeros((2, 3)), np.zeros((2, 3)), np.random.default_rng())
