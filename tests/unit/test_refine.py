"""The depth refinement: its batched pieces against loops over the formulas, its contract, and the
heading it finds on a model whose heading is in a small part."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.pose.refine import (
    MIN_POINTS,
    centred_starts,
    full_search_pose,
    heading_hypotheses,
    kabsch_batched,
    kabsch_weighted,
    refine_pose,
    refine_poses,
    rotation_change,
    y_rotations,
)
from pipelines.pose.scale_check import FrameDepth, seen_through
from pipelines.pose.umeyama_ransac import PoseEstimate, similarity_matrix
from tests.helpers import SCENE_K, mug_frame_instances, mug_scene


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_y_rotations_turn_about_y_by_equal_steps() -> None:
    R = y_rotations(12)
    assert R.shape == (12, 3, 3)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, :, 1], np.broadcast_to([0.0, 1.0, 0.0], (12, 3)), atol=1e-12)  # y stays
    np.testing.assert_allclose(R[3] @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-12)  # 90 degrees: z -> x


def test_kabsch_matches_a_loop_of_single_fits_and_recovers_exact_motions() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(4, 50, 3))
    Rs = np.stack([_random_rotation(rng) for _ in range(4)])
    ts = rng.normal(size=(4, 3))
    exact = np.einsum("hij,hnj->hni", Rs, src) + ts[:, None]
    R, t = kabsch_batched(src, exact)
    np.testing.assert_allclose(R, Rs, atol=1e-9)
    np.testing.assert_allclose(t, ts, atol=1e-9)
    noisy = exact + rng.normal(0, 0.1, exact.shape)
    R, t = kabsch_batched(src, noisy)
    for h in range(4):  # the textbook fit, one pair at a time
        a, b = src[h] - src[h].mean(0), noisy[h] - noisy[h].mean(0)
        u, _, vt = np.linalg.svd(b.T @ a)
        d = np.sign(np.linalg.det(u @ vt))
        ref = u @ np.diag([1.0, 1.0, d]) @ vt
        np.testing.assert_allclose(R[h], ref, atol=1e-9)
        np.testing.assert_allclose(t[h], noisy[h].mean(0) - ref @ src[h].mean(0), atol=1e-9)
    mirrored = src * np.array([1.0, 1.0, -1.0])  # a reflection is no rotation: det stays +1
    R, _ = kabsch_batched(src, mirrored)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    with pytest.raises(ValueError, match=r"\(H, N, 3\)"):
        kabsch_batched(src, src[:, :10])


def test_seen_through_matches_a_loop_reference() -> None:
    rng = np.random.default_rng(1)
    depth = rng.integers(600, 900, (48, 64)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.3] = 0
    frame = FrameDepth.from_mm(depth, SCENE_K)
    X = np.array([0.0, 0.0, 0.7]) + rng.normal(0, 0.06, (3, 80, 3))
    X[0, :5, 2] = -0.1  # behind the camera
    got = seen_through(X, frame, 0.015)
    fx, fy, cx, cy = SCENE_K
    for h in range(3):
        seen = through = 0
        for x, y, z in X[h]:
            if z <= 0:
                continue
            u, v = round(x * fx / z + cx), round(y * fy / z + cy)
            if not (0 <= u < 64 and 0 <= v < 48) or frame.near[v, u] <= 0:
                continue
            seen += 1
            through += frame.near[v, u] > z + 0.015
        assert got[h] == pytest.approx(through / max(seen, 1), abs=1e-12)


def test_refine_finds_the_heading_from_a_turned_start_and_keeps_a_true_pose() -> None:
    rng = np.random.default_rng(2)
    model, s, R, t, seen = mug_scene(rng)
    frame = FrameDepth.from_mm(np.zeros((48, 64), np.uint16), SCENE_K)  # no depth: the points alone decide
    points = seen[rng.choice(len(seen), 256, replace=False)]
    size = np.array([0.74, 0.6, 0.5])
    for turn in (0, 2, 4, 6):  # 0, 60, 120 and 180 degrees about the model's up axis
        start = R @ y_rotations(12)[turn]
        est = PoseEstimate(similarity_matrix(s, start, t), s, size, True)
        got = refine_pose(est, points, model, frame)
        true = PoseEstimate(similarity_matrix(s, R, t), s, size, True)
        assert rotation_change(got, true) < 3.0, turn
        np.testing.assert_allclose(got.sRT[:3, 3], t, atol=0.005)
        assert got.scale == s and got.size is size and got.ok


def test_the_span_keeps_the_start_headings_near_the_network_heading() -> None:
    rng = np.random.default_rng(2)
    model, s, R, t, seen = mug_scene(rng)
    frame = FrameDepth.from_mm(np.zeros((48, 64), np.uint16), SCENE_K)
    points = seen[rng.choice(len(seen), 256, replace=False)]
    est = PoseEstimate(similarity_matrix(s, R @ y_rotations(12)[6], t), s, np.ones(3), True)  # turned 180 degrees
    true = PoseEstimate(similarity_matrix(s, R, t), s, np.ones(3), True)
    for span, n in ((180, 12), (179, 11), (90, 7), (30, 3), (0, 1)):
        hyp = heading_hypotheses(est, points, model, frame, span_deg=span, centre=False)
        assert hyp.R.shape == (n, 3, 3) and hyp.t.shape == (n, 3) and hyp.cost.shape == (n,), span
        both = heading_hypotheses(est, points, model, frame, span_deg=span)  # each heading from both translations
        assert both.R.shape == (2 * n, 3, 3) and both.cost.shape == (2 * n,), span
    assert rotation_change(refine_pose(est, points, model, frame), true) < 3.0  # the half turn found ...
    near = refine_pose(est, points, model, frame, span_deg=90)  # ... and out of reach within a quarter turn
    assert rotation_change(near, true) > 60.0
    np.testing.assert_allclose(refine_pose(est, points, model, frame, span_deg=0).sRT,
                               heading_hypotheses(est, points, model, frame, headings=1).pose(est, 0).sRT)


def test_refine_contract() -> None:
    rng = np.random.default_rng(3)
    model, s, R, t, seen = mug_scene(rng)
    frame = FrameDepth.from_mm(np.zeros((48, 64), np.uint16), SCENE_K)
    est = PoseEstimate(similarity_matrix(s, R, t), s, np.ones(3), True)
    failed = PoseEstimate(np.eye(4), 1.0, np.ones(3), False)
    assert refine_pose(failed, seen, model, frame) is failed
    few = np.repeat(seen[: MIN_POINTS - 1], 8, axis=0)  # repeated points count once
    assert refine_pose(est, few, model, frame) is est
    with pytest.raises(ValueError, match=r"points \(N, 3\)"):
        refine_pose(est, seen[:, :2], model, frame)
    with pytest.raises(ValueError, match=r"model \(Nc, 3\)"):
        refine_pose(est, seen, model[:2], frame)
    with pytest.raises(ValueError, match="headings"):
        refine_pose(est, seen, model, frame, headings=0)
    assert rotation_change(est, failed) == 0.0
    turned = PoseEstimate(similarity_matrix(s, R @ y_rotations(4)[1], t), s, np.ones(3), True)
    assert rotation_change(est, turned) == pytest.approx(90.0)
    assert rotation_change(est, turned, symmetric=True) == pytest.approx(0.0, abs=1e-6)  # y kept
    assert rotation_change(est, turned, folds=4) == pytest.approx(0.0, abs=1e-5)  # a 4-fold object's equal pose
    assert rotation_change(est, turned, folds=3) == pytest.approx(30.0, abs=1e-4)  # 90 deg is 30 from 120
    assert rotation_change(est, turned, folds=1) == pytest.approx(90.0)


def test_the_config_gives_each_category_its_span() -> None:
    from common.errors import UserError
    from pipelines.config import load_pipeline_config
    from tests.helpers import REPO

    cfg = load_pipeline_config(REPO / "configs" / "tiny.yaml", ["eval.refine_span_deg.laptop=90"])
    assert cfg.eval.refine_span_deg.as_tuple() == (180, 180, 180, 180, 90, 180)
    for shipped in ("default", "bench"):  # the CPU configs; the paper's has no refinement
        assert load_pipeline_config(REPO / "configs" / f"{shipped}.yaml").eval.refine_span_deg.laptop == 90
    with pytest.raises(UserError, match=r"eval.refine_span_deg.mug must be in \[0, 180\] degrees, got 270"):
        load_pipeline_config(REPO / "configs" / "tiny.yaml", ["eval.refine_span_deg.mug=270"])
    with pytest.raises(UserError, match="laptops"):
        load_pipeline_config(REPO / "configs" / "tiny.yaml", ["eval.refine_span_deg.laptops=90"])


def test_estimate_poses_wants_a_span_for_each_category() -> None:
    from pipelines.pose.frame_poses import estimate_poses

    with pytest.raises(ValueError, match="spans of the 6 categories, got 5"):
        estimate_poses(None, [], 1, np.random.default_rng(0), spans=(180.0,) * 5)  # checked before the network runs


def test_batched_full_search_equals_the_per_instance_loop() -> None:
    """keep 0: every start of every instance on every point, in one batch, stopped at fixed points, gives the
    loop's poses (heading_hypotheses, its least cost) within rounding; a failed estimate comes back as it is."""
    rng = np.random.default_rng(5)
    ests, points, models, _ = mug_frame_instances(rng)
    frame = FrameDepth.from_mm(np.zeros((48, 64), np.uint16), SCENE_K)
    failed = PoseEstimate(np.eye(4), 1.0, np.ones(3), False)
    spans = [180.0, 90.0, 30.0, 180.0]
    got = refine_poses(ests + [failed], points + [points[0]], np.concatenate([models, models[:1]]), frame, spans,
                       keep=0)
    assert got[3] is failed
    for est, pts, model, span, g in zip(ests, points, models, spans, got):
        want = full_search_pose(est, pts, model, frame, span_deg=span)
        assert rotation_change(g, want) < 1e-5
        np.testing.assert_allclose(g.sRT, want.sRT, atol=1e-9)


def test_coarse_to_fine_batch_equals_one_instance_at_a_time_and_finds_the_headings() -> None:
    rng = np.random.default_rng(6)
    ests, points, models, truth = mug_frame_instances(rng)
    frame = FrameDepth.from_mm(np.zeros((48, 64), np.uint16), SCENE_K)
    got = refine_poses(ests, points, models, frame)
    for est, pts, model, g, true in zip(ests, points, models, got, truth):
        one = refine_pose(est, pts, model, frame)
        np.testing.assert_allclose(g.sRT, one.sRT, atol=1e-9)  # padding to the batch changes nothing
        assert rotation_change(g, true) < 3.0
    with pytest.raises(ValueError, match="span"):
        refine_poses(ests, points, models, frame, [180.0])
    with pytest.raises(ValueError, match="coarse_points"):
        refine_poses(ests, points, models, frame, coarse_points=2)


def _icp_looking_up_every_pair(b, models, steps):
    """ICP as ``_icp`` does it, each hypothesis alone, every point's pair looked up at every step."""
    from scipy.spatial import cKDTree

    R, t = b.R.copy(), b.t.copy()
    d = np.zeros(b.w.shape)
    for h in range(len(R)):
        tree, keep, pairs = cKDTree(models[b.inst[h]]), b.w[h] > 0, None
        for step in range(int(steps[h]) + 1):
            q = (b.P[h] - t[h]) @ R[h] / b.s[h]
            dist, j = tree.query(q[keep])
            if (pairs is not None and np.array_equal(j, pairs)) or step == steps[h]:
                d[h, keep] = dist
                break
            pairs = j
            src = np.zeros(b.P[h].shape)
            src[keep] = b.s[h] * models[b.inst[h]][j]
            R[h:h + 1], t[h:h + 1] = kabsch_weighted(src[None], b.P[h][None], b.w[h][None])
    return R, t, d


def test_icp_keeps_a_pair_only_where_it_must_stand() -> None:
    """The pairs that ``_icp`` does not look up again are those a lookup would find: the same fits and distances
    as looking up every pair at every step, over starts far from and near the truth, with padding."""
    from scipy.spatial import cKDTree

    from pipelines.pose.refine import _Batch, _icp

    rng = np.random.default_rng(11)
    models = rng.normal(0, 0.2, (3, 300, 3))
    H, N = 9, 120
    inst = np.arange(H) % 3
    s = rng.uniform(0.1, 0.3, H)
    R_true = np.stack([_random_rotation(rng) for _ in range(H)])
    t_true = rng.normal(0, 0.1, (H, 3)) + [0, 0, 0.8]
    pick = rng.integers(0, 300, (H, N))
    P = s[:, None, None] * np.einsum("hij,hnj->hni", R_true, models[inst[:, None], pick]) + t_true[:, None]
    P += rng.normal(0, 0.002, P.shape)
    w = np.ones((H, N))
    w[::2, 100:] = 0.0  # padding
    P[w == 0] = 0.0
    turn = np.stack([y_rotations(12)[k] for k in rng.integers(0, 12, H)])  # starts up to half a turn off
    b = _Batch(inst, P, w, s, R_true @ turn, t_true + rng.normal(0, 0.01, (H, 3)), np.zeros((H, 3)))
    steps = np.array([0, 1, 3, 8, 25, 25, 40, 40, 40])
    trees = {i: cKDTree(models[i]) for i in range(3)}
    got, d = _icp(b, trees, models, steps)
    R, t, d_ref = _icp_looking_up_every_pair(b, models, steps)
    np.testing.assert_allclose(got.R, R, atol=1e-12)
    np.testing.assert_allclose(got.t, t, atol=1e-12)
    np.testing.assert_allclose(d, d_ref, atol=1e-12)


def test_centred_starts_put_the_camera_facing_half_on_the_points_centroid() -> None:
    rng = np.random.default_rng(5)
    model, s, R, t, seen = mug_scene(rng)
    H = 4
    Rs = np.stack([R @ y_rotations(H)[h] for h in range(H)])
    ts = t + rng.normal(0, 0.02, (H, 3))
    got = centred_starts(Rs, ts, np.full(H, s), np.repeat(model[None], H, 0), np.repeat(seen.mean(0)[None], H, 0))
    for h in range(H):  # the formula, one hypothesis at a time
        X = s * model @ Rs[h].T + ts[h]
        along = X @ (ts[h] / np.linalg.norm(ts[h]))
        front = X[along <= np.median(along)]
        np.testing.assert_allclose(got[h], ts[h] + seen.mean(0) - front.mean(0), atol=1e-12)
    # a start 3 cm too near the camera, along its line of sight, comes back to within a centimetre
    near = t - 0.03 * t / np.linalg.norm(t)
    back = centred_starts(R[None], near[None], np.array([s]), model[None], seen.mean(0)[None])[0]
    assert np.linalg.norm(back - t) < 0.01 < np.linalg.norm(near - t)


def _turn_about(u: np.ndarray, theta: float) -> np.ndarray:
    u = u / np.linalg.norm(u)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def test_axis_fit_turns_about_the_axis_alone_and_finds_the_least_squares_turn():
    """Against a loop over a fine grid of turns (each with its optimal translation, the weighted means'
    difference); noise-free pairs give back the true turn and translation exactly."""
    from pipelines.pose.refine import axis_fit
    from pipelines.pose.support import turned_onto

    rng = np.random.default_rng(7)
    H, N = 4, 50
    u = rng.normal(size=(H, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    Q = np.linalg.qr(rng.normal(size=(H, 3, 3)))[0]
    Q[:, :, 0] *= np.sign(np.linalg.det(Q))[:, None]  # proper rotations
    R = np.stack([turned_onto(q, uu) for q, uu in zip(Q, u)])  # their y axes on u
    src = rng.normal(0, 0.05, (H, N, 3))
    w = rng.uniform(0.2, 1.0, (H, N))
    w[0, 30:] = 0.0  # padding
    dst = rng.normal(0, 0.05, (H, N, 3))  # unrelated pairs: the least-squares turn is whatever it is
    got_R, got_t = axis_fit(src, dst, w, R, u)
    np.testing.assert_allclose(got_R[:, :, 1], R[:, :, 1], atol=1e-12)  # the y axis stays on the axis
    for h in range(H):
        best, best_cost = None, np.inf
        for theta in np.linspace(-np.pi, np.pi, 20001):
            A = _turn_about(u[h], theta)
            a = src[h] @ (A @ R[h]).T
            t = (w[h] @ (dst[h] - a)) / w[h].sum()
            cost = (w[h] * ((a + t - dst[h]) ** 2).sum(1)).sum()
            if cost < best_cost:
                best, best_cost = (A @ R[h], t), cost
        np.testing.assert_allclose(got_R[h], best[0], atol=1e-3)
        np.testing.assert_allclose(got_t[h], best[1], atol=1e-3)
    A = np.stack([_turn_about(u[h], 0.3 + h) for h in range(H)])
    t_true = rng.normal(0, 0.5, (H, 3))
    exact = np.einsum("hij,hnj->hni", A @ R, src) + t_true[:, None]
    got_R, got_t = axis_fit(src, exact, w, R, u)
    np.testing.assert_allclose(got_R, A @ R, atol=1e-10)
    np.testing.assert_allclose(got_t, t_true, atol=1e-10)
