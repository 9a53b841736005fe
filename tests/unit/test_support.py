"""The support plane and the up axis it gives the refinement: the plane of a rendered-like depth, who stands on it,
the turn onto it, and the heading search about it finding a pose whose up axis the network tilted."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.pose.geometry import axis_rotations
from pipelines.pose.refine import refine_poses, rotation_change, y_rotations
from pipelines.pose.scale_check import FrameDepth
from pipelines.pose.support import laid_onto, standing_up, support_axes, support_plane, turned_onto, up_axes
from pipelines.pose.umeyama_ransac import PoseEstimate, similarity_matrix
from tests.helpers import SCENE_K, mug_scene

K = (300.0, 300.0, 79.5, 59.5)  # 160 x 120


def _table_depth(normal: np.ndarray, offset: float, size=(120, 160)) -> np.ndarray:
    """Depth (H, W) metres of the plane n . p + d = 0 seen through K, 0 where the ray misses it."""
    H, W = size
    fx, fy, cx, cy = K
    rays = np.stack(np.meshgrid((np.arange(W) - cx) / fx, (np.arange(H) - cy) / fy), -1)  # (H, W, 2)
    rays = np.concatenate([rays, np.ones((H, W, 1))], -1)
    z = -offset / (rays @ normal)
    return np.where(z > 0, z, 0.0)


def _rotation_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_the_support_plane_of_a_table_seen_from_above() -> None:
    n = _rotation_x(35.0) @ np.array([0.0, -1.0, 0.0])  # the table's up, the camera looking down on it at 35°
    depth = _table_depth(n, 0.6)
    depth[40:70, 60:100] -= 0.08  # an object standing on it
    plane = support_plane(FrameDepth(depth.astype(np.float32), K))
    assert plane is not None
    np.testing.assert_allclose(plane.normal, n, atol=1e-3)  # the camera on its positive side: the table's up
    assert plane.offset == pytest.approx(0.6, abs=2e-3)
    blob = np.zeros((120, 160), np.float32)
    blob[50:70, 70:90] = 0.5  # a composite's object over a background without depth: no support
    assert support_plane(FrameDepth(blob, K)) is None


def test_who_stands_on_the_support() -> None:
    n = _rotation_x(35.0) @ np.array([0.0, -1.0, 0.0])
    plane = support_plane(FrameDepth(_table_depth(n, 0.6).astype(np.float32), K))
    foot = -0.6 * n  # the point of the plane nearest the camera
    rng = np.random.default_rng(0)
    standing = foot + rng.uniform(0.0, 0.1, (200, 1)) * n + rng.normal(0, 0.02, (200, 3)) * [1, 0, 1]
    np.testing.assert_allclose(standing_up(plane, standing), n, atol=1e-9)
    assert standing_up(plane, standing + 0.3 * n) is None  # floating above it
    assert standing_up(plane, standing - 0.1 * n) is None  # below it
    assert standing_up(None, standing) is None
    assert standing_up(plane, np.zeros((0, 3))) is None
    # on the support every upright category starts standing; one that may lie also starts on its side
    frame = FrameDepth(_table_depth(n, 0.6).astype(np.float32), K)
    got = support_axes(frame, [standing] * 3 + [standing + 0.3 * n], [True, True, False, True],
                       [False, True, True, True])
    np.testing.assert_allclose(got.up[0], n, atol=1e-3)
    assert got.side[0] is None  # upright only: never on its side
    np.testing.assert_allclose(got.up[1], n, atol=1e-3)
    np.testing.assert_allclose(got.side[1], n, atol=1e-3)  # a bottle or can: both
    assert got.up[2] is None and got.side[2] is None  # not an upright category
    assert got.up[3] is None and got.side[3] is None  # off the support
    assert up_axes(frame, [standing], [True])[0] is not None and up_axes(frame, [standing], [False]) is None
    with pytest.raises(ValueError, match="lying flags"):
        support_axes(frame, [standing], [True], [True, False])


def _rotation_and_axis(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random rotation (3, 3) and a random unit axis (3,)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.diag(r))
    up = rng.normal(size=3)
    return (R if np.linalg.det(R) > 0 else -R), up / np.linalg.norm(up)


def _assert_rotation(M: np.ndarray) -> None:
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(M) == pytest.approx(1.0)


def test_turned_onto_takes_the_y_axis_onto_up_and_keeps_the_heading() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        R, up = _rotation_and_axis(rng)
        T = turned_onto(R, up)
        _assert_rotation(T)
        np.testing.assert_allclose(T[:, 1], up, atol=1e-12)
        # the least turn: T R^T turns about an axis orthogonal to both y axes
        axis = np.cross(R[:, 1], up)
        np.testing.assert_allclose((T @ R.T) @ axis, axis, atol=1e-9)
    R = y_rotations(5)[2]
    np.testing.assert_allclose(turned_onto(R, R[:, 1]), R, atol=1e-12)
    flipped = turned_onto(R, -R[:, 1])
    np.testing.assert_allclose(flipped[:, 1], -R[:, 1], atol=1e-12)
    np.testing.assert_allclose(flipped @ flipped.T, np.eye(3), atol=1e-12)


def test_laid_onto_lays_the_y_axis_into_the_plane_by_the_least_turn() -> None:
    rng = np.random.default_rng(3)
    for R, up in (_rotation_and_axis(rng) for _ in range(20)):
        L = laid_onto(R, up)
        _assert_rotation(L)
        assert abs(L[:, 1] @ up) < 1e-12  # y in the plane ...
        assert L[:, 1] @ R[:, 1] > 0  # ... on the side of the plane's axis it was: the least turn keeps its end
        flat = R[:, 1] - (R[:, 1] @ up) * up
        np.testing.assert_allclose(L[:, 1], flat / np.linalg.norm(flat), atol=1e-12)
    R = y_rotations(5)[2]
    L = laid_onto(R, R[:, 1])  # standing on it: laid along its own z axis
    np.testing.assert_allclose(L[:, 1], R[:, 2], atol=1e-12)


def test_axis_rotations_about_y_are_the_heading_turns() -> None:
    np.testing.assert_allclose(axis_rotations(np.array([0.0, 1.0, 0.0]), 2 * np.pi * np.arange(5) / 5),
                               y_rotations(5), atol=1e-12)
    R, up = _rotation_and_axis(np.random.default_rng(5))
    A = axis_rotations(up, np.array([0.7]))[0]
    _assert_rotation(A)
    np.testing.assert_allclose(A @ up, up, atol=1e-12)  # the axis stays
    assert np.degrees(np.arccos((np.trace(A) - 1) / 2)) == pytest.approx(np.degrees(0.7))


def _bottle_points(rng: np.random.Generator, n: int = 1200) -> np.ndarray:
    """A bottle-like model in NOCS units: a body of radius 0.25 for y in [-0.5, 0.1], a neck of 0.08 above."""
    y = rng.uniform(-0.5, 0.5, n)
    r = np.where(y < 0.1, 0.25, 0.08)
    a = rng.uniform(0, 2 * np.pi, n)
    return np.stack([r * np.cos(a), y, r * np.sin(a)], 1)


def test_the_search_on_its_side_turns_a_lying_bottle_end_for_end() -> None:
    """A bottle lying on the table, the network's pose tilted 25° off the table and end for end: standing starts
    and those about its own axis keep the wrong end, the starts laid on the support find it."""
    rng = np.random.default_rng(4)
    model = _bottle_points(rng)
    n = _rotation_x(35.0) @ np.array([0.0, -1.0, 0.0])  # the table's up
    y = np.cross(n, [0.0, 0.0, 1.0])
    y /= np.linalg.norm(y)
    R = np.stack([n, y, np.cross(n, y)], 1)  # lying: y along the table, x up from it
    s, t = 0.25, np.array([0.0, 0.02, 0.7])
    X = s * model @ R.T + t
    seen = X[((X - t) * X).sum(1) < 0]  # the half facing the camera
    frame = FrameDepth.from_mm(np.zeros((48, 64), np.uint16), SCENE_K)  # no depth: the points alone decide
    points = seen[rng.choice(len(seen), 256, replace=False)]
    flip = R @ np.diag([-1.0, -1.0, 1.0])  # end for end: a half turn about its z axis
    start = _rotation_x(25.0) @ flip
    est = PoseEstimate(similarity_matrix(s, start, t), s, np.ones(3), True)
    true = PoseEstimate(similarity_matrix(s, R, t), s, np.ones(3), True)
    got = refine_poses([est], [points], model[None], frame, ups=[n], sides=[n])[0]
    assert rotation_change(got, true, symmetric=True) < 3.0
    assert abs(got.sRT[:3, 1] @ n) / s < 0.01  # held in the plane
    plain = refine_poses([est], [points], model[None], frame)[0]
    assert rotation_change(plain, true, symmetric=True) > 90.0
    standing = refine_poses([est], [points], model[None], frame, ups=[n])[0]
    assert rotation_change(standing, true, symmetric=True) > 45.0
    with pytest.raises(ValueError, match="a side axis or None for each of the 1 instances"):
        refine_poses([est], [points], model[None], frame, sides=[None, None])


def test_the_heading_search_about_the_support_finds_a_tilted_pose() -> None:
    """The network's pose turned by 120° and tilted by 70°: about its own up axis the search ends elsewhere (on
    this mug: the truth from tilts up to 40°, not from 55° on), about the support's it finds the truth."""
    rng = np.random.default_rng(2)
    model, s, R, t, seen = mug_scene(rng)
    frame = FrameDepth.from_mm(np.zeros((48, 64), np.uint16), SCENE_K)  # no depth: the points alone decide
    points = seen[rng.choice(len(seen), 256, replace=False)]
    start = R @ y_rotations(12)[4] @ _rotation_x(70.0)
    est = PoseEstimate(similarity_matrix(s, start, t), s, np.ones(3), True)
    true = PoseEstimate(similarity_matrix(s, R, t), s, np.ones(3), True)
    got = refine_poses([est], [points], model[None], frame, ups=[R[:, 1]])[0]
    assert rotation_change(got, true) < 3.0
    assert got.scale == s and got.ok
    plain = refine_poses([est], [points], model[None], frame, ups=[None])[0]  # None: as without ``ups``
    assert rotation_change(plain, true) > 10.0
    np.testing.assert_array_equal(plain.sRT, refine_poses([est], [points], model[None], frame)[0].sRT)
    with pytest.raises(ValueError, match="an up axis or None for each of the 1 instances"):
        refine_poses([est], [points], model[None], frame, ups=[None, None])
