"""Box and pose geometry: posed boxes, rotations about y, and the pose errors of the NOCS protocol.

Conventions (as everywhere in pipelines/): ``sRT`` (4, 4) = ``[[s R, t], [0, 0, 0, 1]]`` maps NOCS
coordinates (NOCS units) to the OpenCV camera frame (metres); a size (3,) is a model's extent in NOCS
units, so a box is the 8 corners of ``+-size / 2`` transformed by ``sRT``. Corner k has the signs
``CORNER_SIGNS[k]``, the reference code's order (its published IoU pairs corner k with corner k); drawings
and ``pipeline predict``'s files list them in ``SIGN_BIT_ORDER``. Rotation errors are in degrees,
translation errors in centimetres. Symmetry about y is given per pair as folds: 0 continuous, N >= 2
N-fold, 1 none (a bool array reads as continuous or none).
"""

from __future__ import annotations

import numpy as np

CORNER_SIGNS = 0.5 * np.array([[1, 1, 1], [1, 1, -1], [-1, 1, 1], [-1, 1, -1],
                                [1, -1, 1], [1, -1, -1], [-1, -1, 1], [-1, -1, -1]], dtype=np.float64)
# The same corners in sign-bit order, as drawings and pipeline predict's poses.json list them: corner i has the
# signs of i's bits (x, y, z) = (i >> 2, i >> 1, i) & 1, 0 negative; ``box_corners(...)[SIGN_BIT_ORDER]``.
SIGN_BIT_ORDER = np.array([7, 6, 3, 2, 5, 4, 1, 0])
SIGN_BIT_EDGES: tuple[tuple[int, int], ...] = tuple(  # the 12 edges, corners of that order one bit apart
    (i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1)


def check_array(name: str, a: object, tail: tuple[int, ...], expected: str) -> np.ndarray:
    """``a`` as float64 whose trailing axes are ``tail``, else ValueError naming ``name`` and ``expected``."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim < len(tail) or a.shape[a.ndim - len(tail):] != tail:
        raise ValueError(f"{name} must have shape {expected}, got {a.shape}")
    return a


def box_corners(size: np.ndarray, sRT: np.ndarray | None = None) -> np.ndarray:
    """The 8 corners of the box ``+-size / 2`` in ``CORNER_SIGNS`` order: size (..., 3) -> (..., 8, 3), in the
    object's frame, or posed by ``sRT`` (..., 4, 4) (broadcast against size) into the camera frame."""
    size = check_array("size", size, (3,), "(..., 3)")
    corners = size[..., None, :] * CORNER_SIGNS
    return corners if sRT is None else transform_points(sRT, corners)


def transform_points(sRT: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``sRT`` (..., 4, 4) applied to points (..., K, 3) -> (..., K, 3) (homogeneous divide included)."""
    sRT = check_array("sRT", sRT, (4, 4), "(..., 4, 4)")
    points = check_array("points", points, (3,), "(..., K, 3)")
    m = sRT[..., None, :, :]  # (..., 1, 4, 4) against (..., K, 3); tiny batched matmuls are slow, so expand
    x, y, z = points[..., 0, None], points[..., 1, None], points[..., 2, None]
    h = x * m[..., :, 0] + y * m[..., :, 1] + z * m[..., :, 2] + m[..., :, 3]  # (..., K, 4)
    return h[..., :3] / h[..., 3:]


def axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about the unit ``axis`` (3,) by ``angles`` (n,) radians (Rodrigues)."""
    k = np.asarray(axis, np.float64)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.asarray(angles, np.float64)[:, None, None]
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * (Kx @ Kx)


def y_rotation(theta: np.ndarray) -> np.ndarray:
    """4x4 rotations about y by ``theta`` radians: (...) -> (..., 4, 4)."""
    theta = np.asarray(theta, dtype=np.float64)
    m = np.zeros(theta.shape + (4, 4))
    c, s = np.cos(theta), np.sin(theta)
    m[..., 0, 0], m[..., 0, 2], m[..., 2, 0], m[..., 2, 2] = c, s, -s, c
    m[..., 1, 1] = m[..., 3, 3] = 1.0
    return m


def _as_folds(symmetric: np.ndarray) -> np.ndarray:
    """Per pair folds (``symmetry_folds``); a bool array reads as continuous (True) or none (False)."""
    symmetric = np.asarray(symmetric)
    return np.where(symmetric, 0, 1).astype(np.int64) if symmetric.dtype == bool else symmetric.astype(np.int64)


def check_pairs(pred_sRT: np.ndarray, gt_sRT: np.ndarray, symmetric: np.ndarray) -> tuple[np.ndarray, ...]:
    pred_sRT = check_array("pred_sRT", pred_sRT, (4, 4), "(K, 4, 4)")
    gt_sRT = check_array("gt_sRT", gt_sRT, (4, 4), "(K, 4, 4)")
    folds = _as_folds(symmetric)
    if pred_sRT.ndim != 3 or gt_sRT.shape != pred_sRT.shape or folds.shape != pred_sRT.shape[:1]:
        raise ValueError(f"pred_sRT, gt_sRT must be (K, 4, 4) and symmetric (K,), got {pred_sRT.shape}, "
                         f"{gt_sRT.shape} and {folds.shape}")
    if (folds < 0).any():
        raise ValueError(f"symmetry folds must be 0 (continuous), 1 (none) or N >= 2, got {np.unique(folds)}")
    return pred_sRT, gt_sRT, folds


def pose_errors(pred_sRT: np.ndarray, gt_sRT: np.ndarray, symmetric: np.ndarray) -> np.ndarray:
    """Rotation (degrees) and translation (cm) errors of K pairs: (K, 4, 4), (K, 4, 4), (K,) -> (K, 2).

    ``R = M / cbrt(det M)``; continuous pairs: the angle between the y axes; N-fold pairs: the least angle of
    ``R1 Ry(2 pi k / N) R2^T`` over k; others: the angle of ``R1 R2^T``; shift = ``||t1 - t2|| * 100``.
    ``symmetric`` as in ``symmetric_iou_3d``. Degenerate poses (det 0) give NaN, which never passes.
    """
    pred_sRT, gt_sRT, folds = check_pairs(pred_sRT, gt_sRT, symmetric)
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = pred_sRT[:, :3, :3] / np.cbrt(np.linalg.det(pred_sRT[:, :3, :3]))[:, None, None]
        r2 = gt_sRT[:, :3, :3] / np.cbrt(np.linalg.det(gt_sRT[:, :3, :3]))[:, None, None]
        y1, y2 = r1[:, :, 1], r2[:, :, 1]
        cos_sym = (y1 * y2).sum(axis=1) / (np.linalg.norm(y1, axis=1) * np.linalg.norm(y2, axis=1))
        cos_full = ((r1 * r2).sum(axis=(1, 2)) - 1.0) / 2.0  # trace(R1 R2^T) = sum(R1 * R2)
        for n in np.unique(folds[folds >= 2]):
            s = np.nonzero(folds == n)[0]
            rots = y_rotation(2 * np.pi * np.arange(n) / n)[:, :3, :3]  # (N, 3, 3)
            turned = np.matmul(r1[s, None], rots[None])  # (S, N, 3, 3)
            cos_full[s] = (((turned * r2[s, None]).sum(axis=(2, 3)) - 1.0) / 2.0).max(axis=1)
        cos = np.where(folds == 0, cos_sym, cos_full)
        theta = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    shift = np.linalg.norm(pred_sRT[:, :3, 3] - gt_sRT[:, :3, 3], axis=1) * 100.0
    return np.stack([theta, shift], axis=1)
