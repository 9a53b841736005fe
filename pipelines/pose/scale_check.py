"""Depth-consistent scale: Umeyama's scale checked against the depth image, and corrected.

Not part of SPD or 6D-ViT, which recover the pose by Umeyama + RANSAC alone; ``eval.scale_check``
turns it on (the CPU configs do, the paper config does not).

Why. Where the network cannot yet tell an object's orientation, its NOCS estimate of the observed
points collapses towards the middle of the model (the smooth-L1 optimum under ambiguity), and
Umeyama's scale, observed spread over NOCS spread, comes out two to four times too large: boxes
many times their object's size. The depth image refutes such a pose: the camera sees past where
the oversized model would be.

What. The rotation R is kept. For scale factors k on a log grid, the model is placed with scale
k s and Umeyama's translation at that scale, t_k = mean(observed) - k s R mean(NOCS), so the
placed model is X_k = mean(observed) + k s R (model - mean(NOCS)). Each k costs

    cost(k) = max(violated(k) - VIOLATION_TOLERANCE, 0) + COVERAGE_WEIGHT * unexplained(k)

- violated: of the placed model's points that project into the image onto a pixel with depth,
  the fraction whose observed depth lies more than ``margin`` behind them (free space seen
  through the model; an occluder in front of the model is no violation). It grows with k. The
  observed depth of a pixel is the smallest valid depth within RIM_PX pixels, so that points of
  the silhouette's rim and of thin parts (a bottle's neck) that round onto background pixels do
  not count; the tolerance (5 %) absorbs what is left of them on a true pose.
- unexplained: the fraction of observed points farther than UNEXPLAINED_FRACTION * k s (a tenth
  of the placed object's diagonal) from every placed model point. It grows as k shrinks.

The k of least cost wins (ties to the smaller |log k|, so a consistent pose keeps k = 1).

With the category's size range (``pipelines.data.size_prior``: the training instances' box diagonals,
widened by a quarter either way), k is searched over the 4 % steps whose box lies in that range
instead of the fixed grid. Where the depth cannot decide, the range's geometric middle is taken:
no k fits (least cost above NO_FIT_COST: the rotation is wrong, or the object is cut by the
image border) or every k fits alike (costs within FLAT_COST: a sliver with no depth around it).
Without the range such poses came out a quarter to five times their object's size.

``margin`` is absolute: a pose with a somewhat wrong rotation sticks out of the observed surface
by part of the object's depth, and 5 cm (about a third of a mug or camera) tolerates that, so the
check corrects gross scale errors, not rotations.

The frame's part, that observed depth, is computed once per frame (``FrameDepth.from_mm``) and
shared by its instances.

Conventions: OpenCV camera frame, metres; depth (H, W) uint16 millimetres (0 = no depth); K =
(fx, fy, cx, cy); model and NOCS in NOCS units.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial import cKDTree

from pipelines.pose.umeyama_ransac import PoseEstimate, similarity_matrix, unique_valid_rows

MARGIN_M = 0.05
VIOLATION_TOLERANCE = 0.05
RIM_PX = 2
COVERAGE_WEIGHT = 0.5
UNEXPLAINED_FRACTION = 0.1
NO_FIT_COST = 0.2  # with a size range: above this least cost no scale fits the depth (a wrong rotation, a cut object)
_GUARD = 1e-9  # metres, and relative: what rounding cannot reach
FLAT_COST = 0.02  # with a size range: costs this close say nothing (a sliver at the border, no depth around it)
STEP = 0.04  # log step of the scale factors: 4 %
K_GRID = np.exp(STEP * np.arange(-35, 7))  # 0.247 ... 1.27, k = 1 included


def _check(name: str, a: np.ndarray, shape: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or not len(a):
        raise ValueError(f"scale check: expected {name} {shape}, got shape {a.shape}")
    return a


def nearest_depth(depth: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) metres: the smallest valid depth within ``radius`` pixels (a square), 0 where none is."""
    d = np.where(depth > 0, depth.astype(np.float32) / 1000.0, np.float32(np.inf))
    if radius > 0:
        d = cv2.erode(d, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8), borderType=cv2.BORDER_REPLICATE)
    return np.where(np.isfinite(d), d, 0.0)


class FrameDepth(NamedTuple):
    """What the check reads of a frame: ``near`` (H, W), the smallest valid depth within RIM_PX pixels in
    metres (0 = none), and K = (fx, fy, cx, cy)."""

    near: np.ndarray
    K: tuple[float, float, float, float]

    @classmethod
    def from_mm(cls, depth: np.ndarray, K: tuple[float, float, float, float]) -> FrameDepth:
        """From the frame's depth (H, W) uint16 mm; once per frame, for all its instances."""
        depth = np.asarray(depth)
        if depth.ndim != 2:
            raise ValueError(f"scale check: expected depth (H, W), got shape {depth.shape}")
        return cls(nearest_depth(depth, RIM_PX), tuple(K))


def seen_through(X: np.ndarray, frame: FrameDepth, margin: float) -> np.ndarray:
    """(K,) for K placed models X (K, Nc, 3), metres: of each model's points that project onto a pixel with
    depth, the fraction whose observed depth lies more than ``margin`` behind them."""
    fx, fy, cx, cy = frame.K
    h, w = frame.near.shape
    z = X[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(X[..., 0] * fx / z + cx)
        v = np.round(X[..., 1] * fy / z + cy)
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)  # (K, Nc)
    d_obs = np.zeros(z.shape)
    d_obs[inside] = frame.near[v[inside].astype(np.int64), u[inside].astype(np.int64)]
    seen = inside & (d_obs > 0)
    return ((d_obs > z + margin) & seen).sum(1) / np.maximum(seen.sum(1), 1)


def scale_costs(placed_unit: np.ndarray, center: np.ndarray, observed: np.ndarray, frame: FrameDepth,
                ks: np.ndarray, scale: float, margin: float = MARGIN_M) -> np.ndarray:
    """cost(k) for each k of ``ks`` (see the module docstring), vectorised over k: (len(ks),).

    placed_unit: (Nc, 3) = s R (model - mean(NOCS)), the placed model's offsets at k = 1 (metres);
    center: (3,) the observed points' mean; observed: (N, 3) observed points (metres).
    """
    placed_unit = _check("placed_unit", placed_unit, "(Nc, 3)")
    observed = _check("observed", observed, "(N, 3)")
    ks = np.asarray(ks, dtype=np.float64).reshape(-1)
    if not len(ks) or not (ks > 0).all():
        raise ValueError(f"scale check: expected positive scale factors ks, got {ks}")
    X = center + ks[:, None, None] * placed_unit[None]  # (K, Nc, 3)
    violated = np.maximum(seen_through(X, frame, margin) - VIOLATION_TOLERANCE, 0.0)  # (K,)
    return violated + COVERAGE_WEIGHT * _unexplained(placed_unit, observed - center, ks, UNEXPLAINED_FRACTION * scale)


def _unexplained(model: np.ndarray, offsets: np.ndarray, ks: np.ndarray, far: float) -> np.ndarray:
    """(K,) for each k of ``ks``: the fraction of the observed ``offsets`` (N, 3) whose distance to the placed
    model k * ``model`` (Nc, 3) exceeds k * ``far``.

    |q - k p| > far k  <=>  |q / k - p| > far: one tree of the k = 1 model answers every k. The k go in order,
    and a point is looked up only where the answer may differ from its last lookup's: its distance d(k) to the
    model is 1-Lipschitz in q / k, so it lies within |q| |1 / k - 1 / k'| of d(k') (the same answers as a lookup
    of every point at every k, with a fraction of the queries)."""
    tree = cKDTree(model)
    reach = np.sqrt((offsets**2).sum(1)) * (1 + _GUARD)  # (N,) |q|, rounded up
    d_at, inv_at = np.full(len(offsets), np.nan), np.zeros(len(offsets))  # each point's last lookup: d and 1 / k
    out = np.zeros(len(ks))
    for a, k in enumerate(ks):
        spread = reach * np.abs(1.0 / k - inv_at) + _GUARD  # (N,) how far d(k) may lie from d_at
        beyond, within = d_at - spread > far, d_at + spread < far  # decided (neither while d_at is NaN)
        look = ~(beyond | within)
        dd, _ = tree.query(offsets[look] / k)  # the bits of q / k as a lookup of every point would have them
        out[a] = (beyond.sum() + (dd > far).sum()) / len(offsets)
        d_at[look], inv_at[look] = dd, 1.0 / k
    return out


def scale_grid(bounds: tuple[float, float] | None, diagonal: float, ks: np.ndarray = K_GRID) -> np.ndarray:
    """The scale factors k to try: ``ks`` without ``bounds``; with them (the box diagonals in metres a pose
    may have, ``size_prior.admissible``), every 4 % step (k = 1 among the steps) whose box ``k * diagonal``
    lies within them, or, where the bounds are narrower than a step, the one k nearest 1 within them.
    """
    if bounds is None:
        return ks
    if not diagonal > 0:
        raise ValueError(f"scale check: expected a positive box diagonal, got {diagonal}")
    lo, hi = bounds[0] / diagonal, bounds[1] / diagonal
    if not 0 < lo <= hi:
        raise ValueError(f"scale check: expected bounds 0 < smallest <= largest, got {bounds}")
    steps = np.exp(STEP * np.arange(np.ceil(np.log(lo) / STEP), np.floor(np.log(hi) / STEP) + 1))
    return steps if len(steps) else np.array([min(max(1.0, lo), hi)])


def choose_scale(ks: np.ndarray, cost: np.ndarray, typical: float | None = None) -> float:
    """The k of least cost, ties to the smallest |log k| (a consistent pose keeps k = 1). With ``typical``
    (the k of the category's typical size): that k's nearest step where the depth cannot decide, i.e.
    no k fits (least cost above NO_FIT_COST) or all fit alike (costs within FLAT_COST)."""
    if typical is not None and (cost.min() > NO_FIT_COST or np.ptp(cost) < FLAT_COST):
        return float(ks[np.argmin(np.abs(np.log(ks / typical)))])
    return float(ks[np.lexsort((np.abs(np.log(ks)), cost))[0]])


def check_scale(est: PoseEstimate, nocs: np.ndarray, points: np.ndarray, choose: np.ndarray, model: np.ndarray,
                frame: FrameDepth, margin: float = MARGIN_M, ks: np.ndarray = K_GRID,
                size_bounds: tuple[float, float] | None = None) -> PoseEstimate:
    """``est`` (from ``umeyama_ransac.recover_pose`` on the same nocs, points and choose) with its scale and
    translation re-chosen against the frame's depth; the rotation and size are kept.

    nocs, points (N, 3) and choose (N,) as for ``recover_pose`` (repeated indices count once);
    model (Nc, 3) the reconstructed model. ``size_bounds``: the box diagonals (metres) the object
    may have (``size_prior.admissible``): the scale is then chosen among those only (``scale_grid``),
    and where the depth cannot decide, their geometric middle is taken (``choose_scale``).
    A failed estimate (``ok`` False) is returned as it is.
    """
    nocs = _check("nocs", nocs, "(N, 3)")
    points = _check("points", points, "(N, 3)")
    model = _check("model", model, "(Nc, 3)")
    choose = np.asarray(choose)
    if nocs.shape != points.shape or choose.shape != (len(nocs),):
        raise ValueError(f"scale check: nocs (N, 3), points (N, 3) and choose (N,) must agree, got {nocs.shape}, "
                         f"{points.shape} and {choose.shape}")
    if not est.ok:
        return est
    keep = unique_valid_rows(nocs, points, choose)
    if not len(keep):
        return est
    sR = est.sRT[:3, :3]
    s = float(np.cbrt(np.linalg.det(sR)))
    R = sR / s
    center, mu_nocs = points[keep].mean(0), nocs[keep].mean(0)
    placed_unit = s * (model - mu_nocs) @ R.T  # (Nc, 3)
    diagonal = s * float(np.linalg.norm(est.size))  # Umeyama's box diagonal, metres
    ks = scale_grid(size_bounds, diagonal, ks)
    cost = scale_costs(placed_unit, center, points[keep], frame, ks, s, margin)
    typical = None if size_bounds is None else float(np.sqrt(size_bounds[0] * size_bounds[1])) / diagonal
    k = choose_scale(ks, cost, typical)
    t = center - k * s * R @ mu_nocs
    return PoseEstimate(similarity_matrix(k * s, R, t), k * s, est.size, True)
