"""Depth-first instance proposals: the support plane, what stands on it, cut at depth edges.

Frames: the OpenCV camera frame (x right, y down, z forward), metres; depth (H, W) metres with 0
where the sensor has no reading; intrinsics K = (fx, fy, cx, cy) in pixels.

Method (a table-top segmentation, as robots segment unseen objects on a support):

0. Small holes filled: a real sensor reads nothing on dark or shiny patches and in thin bands at edges,
   and those holes cut an object into pieces. Each hole (4-connected pixels with no reading) of at most
   ``fill_holes`` pixels takes, ring by ring from its border, the median depth of its filled 8-neighbours (of
   an even count the larger middle one): a hole takes the surface that surrounds it most, and one inside an
   object stays the object's where it touches the background. Segmentation runs on the filled depth, so a mask
   covers the object's holes; the holes themselves stay without a reading for what comes after.
1. The support plane: RANSAC over a grid subsample of the back-projected points, refined by least
   squares on its inliers, its normal turned towards the camera. A plane is accepted only when its
   inliers cover ``min_plane_fraction`` of the image and reach ``plane_borders`` of its four borders
   (within ``BORDER_CELLS`` grid cells), so that without a support in view (a composite over a
   background with no depth) the side of a large object, or a laptop's base, is not taken for one:
   a support extends beyond the objects on it.
2. Foreground: valid pixels between ``min_height`` and ``max_height`` above the plane (with no
   plane: every valid pixel).
3. Depth edges: a pixel whose depth exceeds a 4-neighbour's by more than ``edge_abs`` metres or
   ``edge_rel`` times its depth lies on the far side of an occluding contour and is cut, so that an
   object and what it hides fall apart.
4. Connected components (4-connected) of what is left with at least ``min_pixels`` pixels; the cut
   pixels are given back to the neighbouring segment of the nearest depth.
5. Unions: two segments that touch in the image (within ``touch_px``), with a depth step of at most ``merge_step``
   between them along their common border, also give their union as a proposal. One object that
   its own parts hide in places (an open laptop: its base in front of the lid's hinge) is then one
   proposal too; the classifier calls a union of two objects background. A fragment (at most
   ``fragment_ratio`` of the other's pixels) may lie up to ``fragment_step`` behind or before it: a mug's
   handle that shows beside its body from behind is a segment of its own, several centimetres deeper.

Each segment is one proposal; a classifier on its crop (classifier.py) says which category it is,
or background (distractors, room clutter, merged or broken segments).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipelines.config import SegmentConfig

SCORE_POINTS = 2000  # RANSAC scores its hypotheses on this many points


def fill_small_holes(depth: np.ndarray, max_pixels: int) -> np.ndarray:
    """``depth`` (H, W) metres with every hole (4-connected zeros) of at most ``max_pixels`` pixels filled, ring by
    ring, with the median depth of each pixel's filled 8-neighbours (step 0 of the module docstring)."""
    holes = depth <= 0
    if max_pixels < 1 or not holes.any():
        return depth
    n, lab, stats, _ = cv2.connectedComponentsWithStats(holes.astype(np.uint8), connectivity=4)
    small = np.zeros(n, bool)
    small[1:] = stats[1:, cv2.CC_STAT_AREA] <= max_pixels
    todo = small[lab] & holes  # (H, W) the pixels to fill
    padded = np.pad(depth.astype(np.float32), 1)  # (H + 2, W + 2), filled in place ring by ring
    out = padded[1:-1, 1:-1]  # (H, W) a view of it
    dy, dx = np.divmod(np.arange(9), 3)  # the 3 x 3 neighbourhood's offsets into the padded map
    kernel = np.ones((3, 3), np.uint8)
    while todo.any():
        ring = todo & cv2.dilate((out > 0).astype(np.uint8), kernel).astype(bool)
        if not ring.any():
            break
        ys, xs = np.nonzero(ring)
        near = padded[ys[:, None] + dy, xs[:, None] + dx]  # (R, 9), 0 where there is no depth yet
        near = np.sort(np.where(near > 0, near, np.inf), axis=1)  # the filled ones first
        count = (near < np.inf).sum(1)
        out[ys, xs] = near[np.arange(len(ys)), count // 2]
        todo &= ~ring
    return out.copy()


class Plane:
    """A plane n . p + d = 0 in the camera frame, |n| = 1, the camera on its positive side (d > 0)."""

    def __init__(self, normal: np.ndarray, offset: float):
        self.normal = np.asarray(normal, np.float64).reshape(3)
        self.offset = float(offset)

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (...,) of points (..., 3) from the plane, positive on the camera's side."""
        return points @ self.normal + self.offset


@dataclass
class Segments:
    """The proposals of one frame."""

    masks: np.ndarray  # (N, H, W) bool: the segments, largest first, then the unions of touching pairs
    plane: Plane | None  # the support, or None where none was found
    n_single: int = 0  # masks[:n_single] are segments, masks[n_single:] unions
    pairs: np.ndarray | None = None  # (N - n_single, 2) int64: the two segments of each union (None: no unions)


def back_project(depth: np.ndarray, K: tuple[float, float, float, float]) -> np.ndarray:
    """(H, W, 3) camera-frame points of a depth image (zeros where depth is 0)."""
    depth = np.asarray(depth, np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    fx, fy, cx, cy = K
    H, W = depth.shape
    u = (np.arange(W, dtype=np.float32) - cx) / fx
    v = (np.arange(H, dtype=np.float32) - cy) / fy
    return np.stack([depth * u[None, :], depth * v[:, None], depth], -1)


def fit_plane(points: np.ndarray, threshold: float, iters: int, rng: np.random.Generator
              ) -> tuple[Plane | None, np.ndarray]:
    """RANSAC plane of points (M, 3) with ``iters`` triplets, refined on its inliers; (plane, inlier mask)."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {points.shape}")
    M = len(points)
    if M < 3:
        return None, np.zeros(M, bool)
    tri = points[rng.integers(0, M, size=(iters, 3))]  # (I, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (I, 3)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        return None, np.zeros(M, bool)
    n, tri = n[ok] / norm[ok, None], tri[ok]
    d = -(n * tri[:, 0]).sum(1)  # (I,)
    score = points[rng.integers(0, M, size=SCORE_POINTS)] if M > SCORE_POINTS else points  # hypotheses scored
    counts = (np.abs(score @ n.T + d) < threshold).sum(0)  # (I,) on a subsample
    top = np.argsort(-counts)[:8]  # the best few scored again on every point
    best = int(top[np.argmax((np.abs(points @ n[top].T + d[top]) < threshold).sum(0))])
    inl = np.abs(points @ n[best] + d[best]) < threshold
    for _ in range(2):  # least squares on the inliers, then their inliers again
        c = points[inl].mean(0)
        normal = np.linalg.svd(points[inl] - c, full_matrices=False)[2][-1]
        off = -float(normal @ c)
        inl = np.abs(points @ normal + off) < threshold
        if inl.sum() < 3:
            return None, inl
    if off < 0:  # the camera (the origin) on the positive side
        normal, off = -normal, -off
    return Plane(normal, off), inl


def _far_side_edges(z: np.ndarray, valid: np.ndarray, edge_abs: float, edge_rel: float) -> np.ndarray:
    """(H, W) bool: pixels deeper than a valid 4-neighbour by more than the edge threshold."""
    tau = np.maximum(edge_abs, edge_rel * z)
    edge = np.zeros(z.shape, bool)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nb = np.roll(z, (dy, dx), (0, 1))
        nb_valid = np.roll(valid, (dy, dx), (0, 1))
        edge |= nb_valid & (z - nb > tau)
    edge[0, :] = edge[-1, :] = False  # np.roll wraps around the border
    edge[:, 0] = edge[:, -1] = False
    return edge & valid


BORDER_CELLS = 2  # grid cells (of 4 px) from an image border that count as reaching it


def borders_reached(grid_valid: np.ndarray, inliers: np.ndarray) -> int:
    """How many of the image's four borders the plane's inliers reach: ``grid_valid`` (h, w) bool, the valid
    cells of the subsample grid, ``inliers`` (M,) bool, one per valid cell in row-major order."""
    grid = np.zeros(grid_valid.shape, bool)
    grid[grid_valid] = inliers
    b = BORDER_CELLS
    return sum(bool(edge.any()) for edge in (grid[:b], grid[-b:], grid[:, :b], grid[:, -b:]))


def depth_segments(depth: np.ndarray, K: tuple[float, float, float, float], params: SegmentConfig | None = None,
                   rng: np.random.Generator | None = None) -> Segments:
    """The proposals of a depth image (H, W) in metres (0: no reading) with intrinsics K; see the module doc."""
    p = params or SegmentConfig()
    depth = np.asarray(depth, np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W) metres, got {depth.shape}")
    rng = rng if rng is not None else np.random.default_rng(0)
    H, W = depth.shape
    depth = fill_small_holes(depth, p.fill_holes)
    valid = depth > 0
    pts = back_project(depth, K)  # (H, W, 3)
    step = 4
    sub = pts[::step, ::step][valid[::step, ::step]]  # (M, 3)
    plane, inl = fit_plane(sub, p.plane_threshold, p.plane_iters, rng) if len(sub) >= 3 else (None, None)
    if plane is not None and (inl.sum() * step * step < p.min_plane_fraction * H * W
                              or borders_reached(valid[::step, ::step], inl) < p.plane_borders):
        plane = None
    if plane is not None:
        h = plane.height(pts)  # (H, W)
        fg = valid & (h > p.min_height) & (h < p.max_height)
    else:
        fg = valid.copy()
    cut = _far_side_edges(depth, valid, p.edge_abs, p.edge_rel) & fg
    core = fg & ~cut
    n, labels, stats, _ = cv2.connectedComponentsWithStats(core.astype(np.uint8), connectivity=4)
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= p.min_pixels]
    keep.sort(key=lambda i: -stats[i, cv2.CC_STAT_AREA])
    keep = keep[: p.max_segments]
    remap = np.zeros(n, np.int32)
    remap[keep] = np.arange(1, len(keep) + 1)
    lab = remap[labels]  # (H, W) 0 = none, 1.. = segment
    # the cut pixels join the 4-neighbouring segment of the nearest depth, if within the edge threshold
    best = np.full((H, W), np.inf, np.float32)
    give = np.zeros((H, W), np.int32)
    tau = np.maximum(p.edge_abs, p.edge_rel * depth)
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nl = np.roll(lab, (dy, dx), (0, 1))
        dz = np.abs(depth - np.roll(depth, (dy, dx), (0, 1)))
        take = cut & (nl > 0) & (dz < best) & (dz <= tau)
        best[take], give[take] = dz[take], nl[take]
    lab = np.where(cut & (give > 0), give, lab)
    masks = np.stack([lab == k for k in range(1, len(keep) + 1)]) if keep else np.zeros((0, H, W), bool)
    pairs = touching_pairs(masks, depth, p.merge_step, p.max_unions, p.fragment_step, p.fragment_ratio, p.touch_px) \
        if p.merge_step > 0 else np.zeros((0, 2), np.int64)
    unions = masks[pairs[:, 0]] | masks[pairs[:, 1]]  # (U, H, W)
    return Segments(np.concatenate([masks, unions]), plane, len(masks), pairs)


def touching_pairs(masks: np.ndarray, depth: np.ndarray, max_step: float, max_unions: int,
                   fragment_step: float = 0.0, fragment_ratio: float = 0.0, touch_px: int = 2) -> np.ndarray:
    """(U, 2) int64: the pairs (i < j) of masks (N, H, W) that touch (within ``touch_px``) with a median depth step
    of at most ``max_step`` metres across their common border, or of ``fragment_step`` where the smaller has at
    most ``fragment_ratio`` of the larger's pixels; the longest borders first, at most ``max_unions``."""
    kernel = np.ones((2 * touch_px + 1, 2 * touch_px + 1), np.uint8)
    area = masks.sum((1, 2)) if len(masks) else np.zeros(0, np.int64)
    grown = [cv2.dilate(m.astype(np.uint8), kernel).astype(bool) for m in masks]
    pairs = []
    for i in range(len(masks)):
        for j in range(i + 1, len(masks)):
            a, b = grown[i] & masks[j], grown[j] & masks[i]  # j's border pixels near i, and i's near j
            za, zb = depth[a & (depth > 0)], depth[b & (depth > 0)]
            if len(za) < 5 or len(zb) < 5:
                continue
            step = max_step
            if min(area[i], area[j]) <= fragment_ratio * max(area[i], area[j]):
                step = max(step, fragment_step)
            if abs(float(np.median(za)) - float(np.median(zb))) <= step:
                pairs.append((-(len(za) + len(zb)), i, j))
    pairs.sort()
    return np.array([(i, j) for _, i, j in pairs[:max_unions]], np.int64).reshape(-1, 2)
