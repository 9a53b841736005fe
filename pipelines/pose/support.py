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
(``Category.can_lie``: bottles, cans) takes the up axis from it only where its estimate stands within
``LIE_DEG`` of the normal: a standing can, not one on its side.

An instance stands on the plane when its observed points lie above it (their median height above
``ABOVE_M``) and reach down to it (their lowest within ``REACH_M``): the up axis is then the plane's normal.

Conventions: OpenCV camera frame, metres; the depth is the scale check's ``FrameDepth.near`` (the nearest
valid depth within two pixels: on a table the plane's own depth to within millimetres).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipelines.config import SegmentConfig
from pipelines.detection.segments import Plane, back_project, borders_reached, fit_plane
from pipelines.pose.scale_check import FrameDepth

GRID = 4  # pixels between the plane fit's samples
ABOVE_M = 0.0  # an instance's points lie above the plane: their median height is above this
REACH_M = 0.12  # ... and they reach down to it: their lowest is within this of the plane (a top view sees the top)
LIE_DEG = 30.0  # a category that may lie takes the support's up axis where its estimate's is within this of it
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


def up_axes(frame: FrameDepth, points: Sequence[np.ndarray], upright: Sequence[bool] | None,
            lying: Sequence[bool] | None = None, axes: Sequence[np.ndarray] | None = None
            ) -> list[np.ndarray | None] | None:
    """Per instance of a frame the up axis its support gives (``standing_up``) where its category stands upright,
    else None; None for the frame when no instance is upright (the plane is then not fitted). ``lying``: per
    instance whether its category may lie on its side, and then it takes the support's axis only where its
    estimate's up axis (``axes``, (3,) each) lies within ``LIE_DEG`` of it."""
    if upright is None or not any(upright):
        return None
    if lying is not None and (axes is None or not len(lying) == len(axes) == len(upright)):
        raise ValueError("up axes: expected an estimate's axis for each instance with lying")
    plane = support_plane(frame)
    out = []
    for i, (u, p) in enumerate(zip(upright, points)):
        up = standing_up(plane, p) if u else None
        if up is not None and lying is not None and lying[i]:
            a = np.asarray(axes[i], np.float64)
            cos = float(a @ up) / max(float(np.linalg.norm(a)), 1e-12)
            up = up if cos >= np.cos(np.radians(LIE_DEG)) else None
        out.append(up)
    return out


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
