"""The support an object stands on: its plane in the frame's depth, and the up axis it gives an upright object.

Objects of the NOCS categories rest on a table (CAMERA25's composites and REAL275 alike, and this project's
scenes, datagen/scene.py): a camera, a mug, a laptop, a bowl stand on their base, so their model's up axis (y)
is the table's normal. The network's NOCS often tilt that axis by tens of degrees for the categories whose
heading it has not learnt (the camera: BENCHMARKS.md, "Where the heading is lost"), and the refinement's
heading search turns about the axis it is given, so a tilted axis leaves every start off the true pose. With
``eval.refine_support`` the refinement (``pipelines.pose.refine``) turns each such pose onto the support's normal
first and searches the headings about it (the same number of starts); without a support in view it searches
about the network's axis, as without the option.

The plane: the depth detector's table-top fit (``pipelines.detection.segments``: RANSAC over a 4-pixel grid of
the back-projected depth, least squares on its inliers, the camera on its positive side), accepted under the
same rule (its inliers cover ``min_plane_fraction`` of the image and reach ``plane_borders`` of its borders), so
that a composite over a background without depth gives none. A category that may lie on its side
(``Category.can_lie``: bottles, cans) also starts from its estimate laid on its side on the support
(``laid_onto``: its y axis into the plane, turned about the normal), so that the search tries both ends of a
lying bottle: the network's NOCS give a lying bottle's axis tens of degrees off and often end for end, and
turning about its own axis, as the upright starts do, never turns it over (docs/experiments.md, "A bottle or can
on its side"). The least cost among both sets decides whether it stands or lies.

An instance stands on the plane when its observed points lie above it (their median height above
``ABOVE_M``) and reach down to it (their lowest within ``REACH_M``): the up axis is then the plane's normal.

Conventions: OpenCV camera frame, metres; the depth is the scale check's ``FrameDepth.near`` (the nearest
valid depth within two pixels: on a table the plane's own depth to within millimetres).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from pipelines.config import SegmentConfig
from pipelines.detection.segments import Plane, back_project, borders_reached, fit_plane
from pipelines.pose.scale_check import FrameDepth

GRID = 4  # pixels between the plane fit's samples
ABOVE_M = 0.0  # an instance's points lie above the plane: their median height is above this
REACH_M = 0.12  # ... and they reach down to it: their lowest is within this of the plane (a top view sees the top)
BELOW_M = 0.03  # no point of the instance lies further below the plane than this (noise, a mask's stray pixels)


def support_plane(frame: FrameDepth, params: SegmentConfig | None = None, seed: int = 0) -> Plane | None:
    """The frame's support plane, or None where the depth shows none (module doc); the same plane for the same
    depth (its RANSAC draws from a generator seeded with ``seed``)."""
    p = params or SegmentConfig()
    depth = np.asarray(frame.near, np.float32)
    if depth.ndim != 2:
        raise ValueError(f"support plane: expected depth (H, W), got shape {depth.shape}")
    H, W = depth.shape
    valid = depth[::GRID, ::GRID] > 0
    pts = back_project(depth[::GRID, ::GRID], _grid_K(frame.K))[valid]  # (M, 3)
    if len(pts) < 3:
        return None
    plane, inl = fit_plane(pts, p.plane_threshold, p.plane_iters, np.random.default_rng(seed))
    if plane is None or inl.sum() * GRID * GRID < p.min_plane_fraction * H * W \
            or borders_reached(valid, inl) < p.plane_borders:
        return None
    return plane


def _grid_K(K: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """The intrinsics of the GRID-strided image: pixel (u, v) of it is (GRID u, GRID v) of the frame."""
    fx, fy, cx, cy = K
    return fx / GRID, fy / GRID, cx / GRID, cy / GRID


def standing_up(plane: Plane | None, points: np.ndarray) -> np.ndarray | None:
    """The up axis (3,) that the support gives an instance whose observed points (N, 3) stand on it, else None."""
    if plane is None:
        return None
    points = np.asarray(points, np.float64)
    points = points[np.isfinite(points).all(1)] if points.ndim == 2 and points.shape[1] == 3 else points[:0]
    if len(points) == 0:
        return None
    h = plane.height(points)
    if np.median(h) > ABOVE_M and h.min() < REACH_M and h.min() > -BELOW_M:
        return plane.normal.copy()
    return None


class SupportAxes(NamedTuple):
    """Per instance of a frame, the support's normal where the refinement starts from it (else None): ``up``, the
    pose turned to stand on it (its y axis onto the normal); ``side``, the pose laid on its side on it (its y
    axis into the plane); both turn about the normal."""

    up: list[np.ndarray | None]
    side: list[np.ndarray | None]


def support_axes(frame: FrameDepth, points: Sequence[np.ndarray], upright: Sequence[bool] | None,
                 lying: Sequence[bool] | None = None) -> SupportAxes | None:
    """The support's starts of a frame's instances: an instance on the support (``standing_up``) whose category
    stands upright gets ``up``, and also ``side`` where its category may lie on its side (``lying``, per instance);
    None for the frame when no instance is upright (the plane is then not fitted)."""
    if upright is None or not any(upright):
        return None
    if lying is not None and len(lying) != len(upright):
        raise ValueError(f"support axes: expected {len(upright)} lying flags, got {len(lying)}")
    plane = support_plane(frame)
    ups = [standing_up(plane, p) if u else None for u, p in zip(upright, points)]
    sides = [up if up is not None and lying is not None and lying[i] else None for i, up in enumerate(ups)]
    return SupportAxes(ups, sides)


def up_axes(frame: FrameDepth, points: Sequence[np.ndarray], upright: Sequence[bool] | None
            ) -> list[np.ndarray | None] | None:
    """``support_axes``' standing starts alone: per instance the up axis its support gives, or None."""
    found = support_axes(frame, points, upright)
    return None if found is None else found.up


def laid_onto(R: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``R`` (3, 3) turned by the least rotation that lays its y axis into the plane orthogonal to ``up`` (3,):
    the pose of an object on its side on a support with that normal (its y axis laid along its z where y is the
    normal)."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    y = R[:, 1] / np.linalg.norm(R[:, 1])
    flat = y - (y @ u) * u
    if np.linalg.norm(flat) < 1e-9:  # standing on it: y laid along the model's z axis (in the plane then)
        return turned_onto(R, R[:, 2] - (R[:, 2] @ u) * u)
    return turned_onto(R, flat)


def turned_onto(R: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``R`` (3, 3) turned by the least rotation that takes its y axis onto ``up`` (3,): the same heading, as
    near as the new up axis allows."""
    y = R[:, 1] / np.linalg.norm(R[:, 1])
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    axis = np.cross(y, up)
    s, c = np.linalg.norm(axis), float(np.clip(y @ up, -1.0, 1.0))
    if s < 1e-12:
        if c > 0:
            return R.copy()
        # opposite: a half turn about any axis orthogonal to y (the model's x axis)
        x = R[:, 0] / np.linalg.norm(R[:, 0])
        return (2 * np.outer(x, x) - np.eye(3)) @ R
    k = axis / s
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    A = np.eye(3) + s * Kx + (1 - c) * Kx @ Kx  # Rodrigues: the turn by atan2(s, c) about k
    return A @ R
