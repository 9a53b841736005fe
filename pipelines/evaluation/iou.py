"""3D IoU of posed boxes, in the protocol's two formulas, and its maximum over a symmetry's turns.

``"published"`` keeps the defect of the reference code (bounds by ``amax/amin(axis=0)`` of the (3, 8) corner
array, i.e. per *corner* over xyz, giving 8-vectors whose products are taken as volumes); ``"corrected"``
takes the bounds per axis over the corners. docs/evaluation.md gives the protocol; boxes and folds are
``pipelines.pose.geometry``'s.
"""

from __future__ import annotations

import numpy as np

from pipelines.pose.geometry import box_corners, check_array, check_pairs, y_rotation

N_SYMMETRY_ROTATIONS = 20
FORMULAS: tuple[str, ...] = ("published", "corrected")


def check_formula(formula: str) -> str:
    """``formula`` if it is one of ``FORMULAS``, else ValueError."""
    if formula not in FORMULAS:
        raise ValueError(f"formula must be one of {FORMULAS}, got {formula!r}")
    return formula


def _bounds(corners: np.ndarray, formula: str) -> tuple[np.ndarray, np.ndarray]:
    if check_formula(formula) == "published":  # amax/amin over axis 0 of the (3, 8) array: per corner, over xyz
        return corners.min(axis=-1), corners.max(axis=-1)  # (..., 8)
    return corners.min(axis=-2), corners.max(axis=-2)  # corrected: per axis, over the corners (..., 3)


def _iou_from_corners(c1: np.ndarray, c2: np.ndarray, formula: str) -> np.ndarray:
    lo1, hi1 = _bounds(c1, formula)
    lo2, hi2 = _bounds(c2, formula)
    extent = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
    inter = np.where(extent.min(axis=-1) < 0, 0.0, np.prod(extent, axis=-1))
    union = np.prod(hi1 - lo1, axis=-1) + np.prod(hi2 - lo2, axis=-1) - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def iou_3d(pred_sRT: np.ndarray, gt_sRT: np.ndarray, pred_size: np.ndarray, gt_size: np.ndarray,
           formula: str = "published") -> np.ndarray:
    """3D IoU of posed boxes, no symmetry: sRTs (..., 4, 4), sizes (..., 3) (broadcast) -> (...)."""
    return _iou_from_corners(box_corners(pred_size, pred_sRT), box_corners(gt_size, gt_sRT), formula)


def symmetric_iou_3d(pred_sRT: np.ndarray, gt_sRT: np.ndarray, pred_size: np.ndarray, gt_size: np.ndarray,
                     symmetric: np.ndarray, formula: str = "published") -> np.ndarray:
    """The protocol's 3D IoU of K pairs: (K, 4, 4), (K, 4, 4), (K, 3), (K, 3), symmetric (K,) -> (K,).

    ``symmetric``: bool (continuous or none) or the folds of ``symmetry_folds``. Continuous: the maximum over
    ``pred_sRT @ Ry(2 pi k / 20)``, k = 0..19 (starting at 0), as the protocol has it; N-fold: the maximum
    over ``pred_sRT @ Ry(2 pi k / N)``, k = 0..N-1.
    """
    pred_sRT, gt_sRT, folds = check_pairs(pred_sRT, gt_sRT, symmetric)
    k = len(pred_sRT)
    pred_size = check_array("pred_size", pred_size, (3,), "(K, 3)")
    gt_size = check_array("gt_size", gt_size, (3,), "(K, 3)")
    if pred_size.shape != (k, 3) or gt_size.shape != (k, 3):
        raise ValueError(f"pred_size and gt_size must be ({k}, 3), got {pred_size.shape} and {gt_size.shape}")
    gt_corners = box_corners(gt_size, gt_sRT)
    out = iou_3d(pred_sRT, gt_sRT, pred_size, gt_size, formula)
    for n in np.unique(folds):
        if n == 1:
            continue
        steps = N_SYMMETRY_ROTATIONS if n == 0 else int(n)
        s = np.nonzero(folds == n)[0]
        rots = y_rotation(2 * np.pi * np.arange(steps) / steps)  # (R, 4, 4)
        rotated = np.matmul(pred_sRT[s, None], rots[None])  # (S, R, 4, 4)
        corners = box_corners(pred_size[s, None, :], rotated)  # (S, R, 8, 3)
        ious = _iou_from_corners(corners, gt_corners[s, None], formula)  # (S, R)
        out[s] = np.fmax.reduce(ious, axis=1, initial=0.0)
    return out
