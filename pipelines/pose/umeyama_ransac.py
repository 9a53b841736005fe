"""Pose recovery: Umeyama similarity fit and SPD's RANSAC around it.

Conventions
-----------
- Camera frame: OpenCV (x right, y down, z forward), metres.
- NOCS coordinates are in NOCS units (the object's bounding-box diagonal is 1, centred at 0).
- A predicted NOCS map relates to the observed points by ``p_cam = s R p_nocs + t``; so the fit's
  *source* is the NOCS prediction and its *target* the back-projected depth points.
- ``sRT`` is the 4x4 matrix ``[[s R, t], [0, 0, 0, 1]]``.

Umeyama (1991): with centred source X and target Y (N, 3), the cross-covariance
``Sigma = Y^T X / N = U D V^T``; ``S = diag(1, 1, -1)`` when ``det(U) det(V) < 0`` (a reflection)
and the identity otherwise; ``R = U S V^T``, ``s = trace(D S) / sigma_x^2`` with ``sigma_x^2`` the
sum of the per-axis (population) variances of the source, ``t = mean(Y) - s R mean(X)``.

RANSAC (as in SPD's ``estimateSimilarityTransform``): inlier threshold = source diameter / 10
(diameter = 2 x the largest distance to the source centroid), multiplied by the hypothesis' scale
(the residual lives in target units); a point is an inlier when its residual is strictly below
that. Up to 128 iterations, each a Umeyama fit on 5 indices drawn with replacement; after
iteration ``i`` (0-based) stop once ``1 - (1 - r^5)^i > 0.99`` with ``r`` the best inlier ratio so
far; if the best ratio is < 0.1 give up (identity pose), else refit on the best hypothesis'
inliers. All index draws are made up front from the given ``np.random.Generator``, and
hypotheses are evaluated in batches (batched SVD, batched residuals); the result is the one the
sequential loop with the same draws gives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pipelines.data.size_prior import model_size

MIN_POINTS = 32  # fewer valid points than this: identity pose (SPD's rule)


class Similarity(NamedTuple):
    """``target ~ scale * rotation @ source + translation``."""

    scale: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)


@dataclass(frozen=True)
class RansacResult:
    """Outcome of :func:`ransac_umeyama`; on failure (``ok`` False) the identity similarity."""

    scale: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    inliers: np.ndarray  # (N,) bool, the best hypothesis' inliers (all False on failure)
    inlier_ratio: float  # best hypothesis' inlier ratio
    iterations: int  # hypotheses drawn before the early stop
    ok: bool


@dataclass(frozen=True)
class PoseEstimate:
    """One instance's recovered pose and size."""

    sRT: np.ndarray  # (4, 4) [[s R, t], [0, 0, 0, 1]], camera frame, metres
    scale: float  # s (metres per NOCS unit)
    size: np.ndarray  # (3,) 2 max |p| per axis of the reconstructed model, NOCS units
    ok: bool  # False: fewer than MIN_POINTS points or RANSAC gave up (identity pose)


def _check_points(name: str, a: np.ndarray, batched: bool = False) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if batched:
        if a.ndim != 3 or a.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (B, N, 3), got {a.shape}")
    elif a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    return a


def rotation_from_covariance(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares rotations of B cross-covariances (B, 3, 3) = sum target x source^T: R = U S V^T with
    the reflection fix; returns R (B, 3, 3), the singular values (B, 3) and the signs S (B, 3)."""
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones_like(d)
    sign[np.linalg.det(u) * np.linalg.det(vt) < 0, 2] = -1.0
    return np.einsum("bij,bj,bjk->bik", u, sign, vt), d, sign


def umeyama_batched(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Umeyama fits of B point-set pairs at once.

    source, target: (B, N, 3). Returns scale (B,), rotation (B, 3, 3), translation (B, 3).
    A degenerate source (zero variance) gives scale NaN.
    """
    source = _check_points("source", source, batched=True)
    target = _check_points("target", target, batched=True)
    if source.shape != target.shape:
        raise ValueError(f"source and target must have the same shape (B, N, 3), got {source.shape} and {target.shape}")
    n = source.shape[1]
    mu_x = source.mean(axis=1)
    mu_y = target.mean(axis=1)
    xc = source - mu_x[:, None, :]
    yc = target - mu_y[:, None, :]
    cov = np.einsum("bni,bnj->bij", yc, xc) / n  # (B, 3, 3) = Y^T X / N
    rot, d, sign = rotation_from_covariance(cov)
    var = np.einsum("bni,bni->b", xc, xc) / n  # sum of per-axis population variances
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(var > 0, (d * sign).sum(axis=1) / np.where(var > 0, var, 1.0), np.nan)
    trans = mu_y - scale[:, None] * np.einsum("bij,bj->bi", rot, mu_x)
    return scale, rot, trans


def umeyama(source: np.ndarray, target: np.ndarray) -> Similarity:
    """Least-squares similarity ``target ~ s R source + t`` (Umeyama 1991, with the reflection fix).

    source, target: (N, 3), N >= 3 (corresponding rows). Raises ValueError on bad shapes or a
    source with zero variance.
    """
    source = _check_points("source", source)
    target = _check_points("target", target)
    if source.shape != target.shape:
        raise ValueError(f"source and target must have the same shape (N, 3), got {source.shape} and {target.shape}")
    if len(source) < 3:
        raise ValueError(f"need at least 3 point pairs, got {len(source)}")
    s, r, t = umeyama_batched(source[None], target[None])
    if not np.isfinite(s[0]):
        raise ValueError("source points are all identical (zero variance)")
    return Similarity(float(s[0]), r[0], t[0])


def ransac_umeyama(source: np.ndarray, target: np.ndarray, rng: np.random.Generator, max_iterations: int = 128,
                   sample_size: int = 5, confidence: float = 0.99, min_inlier_ratio: float = 0.1,
                   batch: int = 16) -> RansacResult:
    """SPD's RANSAC similarity fit ``target ~ s R source + t`` (see the module docstring).

    source, target: (N, 3) corresponding points, N >= 3; ``rng`` draws the samples. ``batch``
    hypotheses are evaluated at a time (it changes the speed only, never the result).
    """
    source = _check_points("source", source)
    target = _check_points("target", target)
    if source.shape != target.shape:
        raise ValueError(f"source and target must have the same shape (N, 3), got {source.shape} and {target.shape}")
    n = len(source)
    if n < 3:
        raise ValueError(f"need at least 3 point pairs, got {n}")
    if max_iterations < 1 or sample_size < 3 or batch < 1:
        raise ValueError("max_iterations and batch must be >= 1 and sample_size >= 3")
    centroid = source.mean(axis=0)
    diameter = 2.0 * np.sqrt(((source - centroid) ** 2).sum(axis=1).max())
    base_threshold = diameter / 10.0
    samples = rng.integers(0, n, size=(max_iterations, sample_size))
    source_t, target_t = np.ascontiguousarray(source.T), np.ascontiguousarray(target.T)  # (3, N)

    best_ratio, best_inliers, iterations = 0.0, None, max_iterations
    for start in range(0, max_iterations, batch):
        idx = samples[start:start + batch]  # (b, k)
        s, r, t = umeyama_batched(source[idx], target[idx])
        d = np.matmul(s[:, None, None] * r, source_t)  # (b, 3, N)
        d -= target_t
        d += t[:, :, None]
        d *= d
        resid = np.sqrt(d[:, 0] + d[:, 1] + d[:, 2])  # (b, N)
        with np.errstate(invalid="ignore"):
            inl = resid < (s * base_threshold)[:, None]  # NaN scale: no inliers
        ratios = inl.sum(axis=1) / n
        # replay the sequential loop: running best (strict improvement), then the stop test
        stop_at = None
        for k in range(len(idx)):
            if ratios[k] > best_ratio:
                best_ratio, best_inliers = float(ratios[k]), inl[k]
            i = start + k
            if 1.0 - (1.0 - best_ratio ** sample_size) ** i > confidence:
                stop_at = i
                break
        if stop_at is not None:
            iterations = stop_at + 1
            break

    if best_inliers is None or best_ratio < min_inlier_ratio:
        return RansacResult(1.0, np.eye(3), np.zeros(3), np.zeros(n, dtype=bool), best_ratio, iterations, False)
    s, r, t = umeyama_batched(source[best_inliers][None], target[best_inliers][None])
    if not np.isfinite(s[0]):
        return RansacResult(1.0, np.eye(3), np.zeros(3), np.zeros(n, dtype=bool), best_ratio, iterations, False)
    return RansacResult(float(s[0]), r[0], t[0], best_inliers.copy(), best_ratio, iterations, True)


def similarity_matrix(scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """The 4x4 ``[[s R, t], [0, 0, 0, 1]]`` of a similarity; rotation (3, 3), translation (3,)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    if rotation.shape != (3, 3) or translation.shape != (3,):
        raise ValueError(f"rotation must be (3, 3) and translation (3,), got {rotation.shape} and {translation.shape}")
    m = np.eye(4)
    m[:3, :3] = scale * rotation
    m[:3, 3] = translation
    return m


def unique_valid_rows(nocs: np.ndarray, points: np.ndarray, choose: np.ndarray) -> np.ndarray:
    """Indices of the rows that fit on: the first of each pixel index of ``choose`` (wrap-padding repeats
    some), of those the rows whose NOCS and point are finite."""
    _, keep = np.unique(choose, return_index=True)
    return keep[np.isfinite(nocs[keep]).all(axis=1) & np.isfinite(points[keep]).all(axis=1)]


def recover_pose(nocs: np.ndarray, points: np.ndarray, choose: np.ndarray, model: np.ndarray,
                 rng: np.random.Generator) -> PoseEstimate:
    """One instance's pose from its predicted NOCS and observed points.

    nocs: (N, 3) predicted NOCS coordinates (NOCS units); points: (N, 3) the observed points in
    the camera frame (metres); choose: (N,) pixel indices of the points (wrap-padding repeats
    some: only the first occurrence of each index is kept); model: (Nc, 3) the reconstructed
    model (prior + deformation, NOCS units). Rows with non-finite values are dropped too. With
    fewer than 32 remaining points, or when RANSAC gives up, the pose is the identity
    (``ok`` False); the size always comes from the model.
    """
    nocs = _check_points("nocs", nocs)
    points = _check_points("points", points)
    choose = np.asarray(choose)
    if points.shape != nocs.shape or choose.shape != (len(nocs),):
        raise ValueError(f"nocs (N, 3), points (N, 3) and choose (N,) must agree, got {nocs.shape}, "
                         f"{points.shape} and {choose.shape}")
    size = model_size(model)
    keep = unique_valid_rows(nocs, points, choose)
    if len(keep) < MIN_POINTS:
        return PoseEstimate(np.eye(4), 1.0, size, False)
    res = ransac_umeyama(nocs[keep], points[keep], rng)
    if not res.ok:
        return PoseEstimate(np.eye(4), 1.0, size, False)
    return PoseEstimate(similarity_matrix(res.scale, res.rotation, res.translation), res.scale, size, True)
