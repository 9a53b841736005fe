"""The NOCS evaluation protocol (as in the NOCS / SPD code behind every paper's tables), and Chamfer.

Conventions
-----------
- Poses ``sRT`` (4, 4) = ``[[s R, t], [0, 0, 0, 1]]`` map NOCS coordinates to the camera frame
  (OpenCV, metres); sizes (3,) are model extents in NOCS units, so a box is the 8 corners of
  ``+-size / 2`` transformed by ``sRT``.
- Class ids 1..K = the categories of the set (``datagen.categories``; the NOCS six by default:
  bottle, bowl, camera, can, laptop, mug); other ids are ignored, as in the reference code.
- Rotation errors in degrees, translation errors in centimetres; 3D IoU thresholds are
  fractions; every AP is a fraction in [0, 1].

The protocol (docs/evaluation.md):

1. 3D IoU of the axis-aligned bounds of the two boxes' corners, in one of two formulas:
   ``"published"`` keeps the defect of the reference code (bounds by ``amax/amin(axis=0)`` of the
   (3, 8) corner array, i.e. per *corner* over xyz, giving 8-vectors whose products are taken as
   volumes); ``"corrected"`` takes the bounds per axis over the corners. Results of the two are
   reported separately, never mixed.
2. Symmetric cases (bottle, bowl, can; mug when the GT's handle is hidden, handle_visibility 0):
   IoU = max over k = 0..19 of IoU(pred_sRT @ Ry(2 pi k / 20), gt); rotation error = angle between
   the two y axes. Otherwise the angle of ``R1 R2^T`` (cosine clipped to [-1, 1]), where each
   ``R = M / cbrt(det M)`` of the 3x3 block M. A category of N-fold symmetry (not in NOCS, whose six
   are continuous or none) takes both the IoU and the angle at the best of ``pred_sRT @ Ry(2 pi k / N)``,
   k = 0..N-1.
3. Per image and class: predictions sorted by descending score; IoU matching per threshold
   (:func:`match_by_iou`); pose matching (:func:`match_by_pose`) among the predictions and GTs
   matched at IoU 0.1 (``use_matches_for_pose``), so GTs missed at IoU 0.1 do not count in the
   pose recall (as in the reference).
4. AP per class over all images (:func:`average_precision`); the mean is the plain mean of the
   per-class APs (of the set's K classes). A class without any GT gets AP 0 (the reference gives 0
   without predictions and NaN with some).

Faithfulness details: pairwise IoUs are stored in float32 before matching and recalls are
float32, as in the reference; thresholds are ``i / 100``, ``i / 2`` exactly (a strict ``>``
compares against them). Everything else is computed in float64, batched over all pairs of a
dataset; only the greedy matching loops over predictions and GTs of one image and class
(vectorised over all thresholds at once).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from datagen.categories import NOCS, CategorySet

IOU_THRESHOLDS: tuple[float, ...] = tuple(i / 100 for i in range(101))
DEGREE_THRESHOLDS: tuple[float, ...] = tuple(float(d) for d in range(61)) + (360.0,)
SHIFT_THRESHOLDS: tuple[float, ...] = tuple(i / 2 for i in range(21)) + (100.0,)
POSE_IOU_THRESHOLD = 0.1
N_SYMMETRY_ROTATIONS = 20
FORMULAS: tuple[str, ...] = ("published", "corrected")
SUMMARY_KEYS: tuple[str, ...] = ("3D25", "3D50", "3D75", "5deg2cm", "5deg5cm", "5deg10cm", "10deg2cm", "10deg5cm",
                                 "10deg10cm")
_SUMMARY_IOU = {"3D25": 0.25, "3D50": 0.5, "3D75": 0.75}
_SUMMARY_POSE = {"5deg2cm": (5, 2), "5deg5cm": (5, 5), "5deg10cm": (5, 10), "10deg2cm": (10, 2),
                 "10deg5cm": (10, 5), "10deg10cm": (10, 10)}
RESULT_KEYS: tuple[str, ...] = ("gt_class_ids", "gt_bboxes", "gt_RTs", "gt_scales", "gt_handle_visibility",
                                "pred_class_ids", "pred_bboxes", "pred_scores", "pred_RTs", "pred_scales")
# corner signs in the reference's order (the published formula pairs corner k with corner k)
_CORNER_SIGNS = 0.5 * np.array([[1, 1, 1], [1, 1, -1], [-1, 1, 1], [-1, 1, -1],
                                [1, -1, 1], [1, -1, -1], [-1, -1, 1], [-1, -1, -1]], dtype=np.float64)


# ---------------------------------------------------------------- geometry

def _arr(name: str, a: object, tail: tuple[int, ...], expected: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim < len(tail) or a.shape[a.ndim - len(tail):] != tail:
        raise ValueError(f"{name} must have shape {expected}, got {a.shape}")
    return a


def box_corners(size: np.ndarray) -> np.ndarray:
    """The 8 corners of ``+-size / 2``: size (..., 3) -> (..., 8, 3), in the reference's corner order."""
    size = _arr("size", size, (3,), "(..., 3)")
    return size[..., None, :] * _CORNER_SIGNS


def transform_points(sRT: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``sRT`` (..., 4, 4) applied to points (..., K, 3) -> (..., K, 3) (homogeneous divide included)."""
    sRT = _arr("sRT", sRT, (4, 4), "(..., 4, 4)")
    points = _arr("points", points, (3,), "(..., K, 3)")
    m = sRT[..., None, :, :]  # (..., 1, 4, 4) against (..., K, 3); tiny batched matmuls are slow, so expand
    x, y, z = points[..., 0, None], points[..., 1, None], points[..., 2, None]
    h = x * m[..., :, 0] + y * m[..., :, 1] + z * m[..., :, 2] + m[..., :, 3]  # (..., K, 4)
    return h[..., :3] / h[..., 3:]


def box_corners_camera(sRT: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Corners of the box ``size`` (..., 3) posed by ``sRT`` (..., 4, 4) -> (..., 8, 3)."""
    return transform_points(sRT, box_corners(size))


def _bounds(corners: np.ndarray, formula: str) -> tuple[np.ndarray, np.ndarray]:
    if formula == "published":  # amax/amin over axis 0 of the (3, 8) array: per corner, over xyz
        return corners.min(axis=-1), corners.max(axis=-1)  # (..., 8)
    if formula == "corrected":  # per axis, over the corners
        return corners.min(axis=-2), corners.max(axis=-2)  # (..., 3)
    raise ValueError(f"formula must be one of {FORMULAS}, got {formula!r}")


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
    return _iou_from_corners(box_corners_camera(pred_sRT, pred_size), box_corners_camera(gt_sRT, gt_size), formula)


def y_rotation(theta: np.ndarray) -> np.ndarray:
    """4x4 rotations about y by ``theta`` radians: (...) -> (..., 4, 4)."""
    theta = np.asarray(theta, dtype=np.float64)
    m = np.zeros(theta.shape + (4, 4))
    c, s = np.cos(theta), np.sin(theta)
    m[..., 0, 0], m[..., 0, 2], m[..., 2, 0], m[..., 2, 2] = c, s, -s, c
    m[..., 1, 1] = m[..., 3, 3] = 1.0
    return m


def symmetry_folds(class_ids: np.ndarray, handle_visibility: np.ndarray, categories: CategorySet = NOCS
                   ) -> np.ndarray:
    """(K,) class ids and GT handle visibilities -> (K,) int: each GT's symmetry about y as the protocol scores
    it: 0 continuous (bottle, bowl, can; a mug whose handle is hidden), N >= 2 N-fold, 1 none."""
    class_ids = np.asarray(class_ids)
    handle_visibility = np.asarray(handle_visibility)
    if class_ids.shape != handle_visibility.shape:
        raise ValueError(f"class_ids and handle_visibility must have the same shape (K,), got {class_ids.shape} "
                         f"and {handle_visibility.shape}")
    table = np.array([1, *categories.folds()], dtype=np.int64)  # class id -> folds (0: background, none)
    hidden = np.zeros(len(categories) + 1, dtype=bool)
    hidden[[i + 1 for i in categories.hidden_symmetric_ids()]] = True
    ids = class_ids.astype(np.int64)
    ids = np.where((ids >= 1) & (ids <= len(categories)), ids, 0)  # ids outside the set: none (ignored later)
    return np.where(hidden[ids] & (handle_visibility == 0), 0, table[ids])


def is_symmetric(class_ids: np.ndarray, handle_visibility: np.ndarray, categories: CategorySet = NOCS
                 ) -> np.ndarray:
    """(K,) bool: the continuously y-symmetric cases of the protocol (``symmetry_folds`` == 0)."""
    return symmetry_folds(class_ids, handle_visibility, categories) == 0


def _as_folds(symmetric: np.ndarray) -> np.ndarray:
    """Per pair folds (``symmetry_folds``); a bool array reads as continuous (True) or none (False)."""
    symmetric = np.asarray(symmetric)
    return np.where(symmetric, 0, 1).astype(np.int64) if symmetric.dtype == bool else symmetric.astype(np.int64)


def _check_pairs(pred_sRT: np.ndarray, gt_sRT: np.ndarray, symmetric: np.ndarray) -> tuple[np.ndarray, ...]:
    pred_sRT = _arr("pred_sRT", pred_sRT, (4, 4), "(K, 4, 4)")
    gt_sRT = _arr("gt_sRT", gt_sRT, (4, 4), "(K, 4, 4)")
    folds = _as_folds(symmetric)
    if pred_sRT.ndim != 3 or gt_sRT.shape != pred_sRT.shape or folds.shape != pred_sRT.shape[:1]:
        raise ValueError(f"pred_sRT, gt_sRT must be (K, 4, 4) and symmetric (K,), got {pred_sRT.shape}, "
                         f"{gt_sRT.shape} and {folds.shape}")
    if (folds < 0).any():
        raise ValueError(f"symmetry folds must be 0 (continuous), 1 (none) or N >= 2, got {np.unique(folds)}")
    return pred_sRT, gt_sRT, folds


def symmetric_iou_3d(pred_sRT: np.ndarray, gt_sRT: np.ndarray, pred_size: np.ndarray, gt_size: np.ndarray,
                     symmetric: np.ndarray, formula: str = "published") -> np.ndarray:
    """The protocol's 3D IoU of K pairs: (K, 4, 4), (K, 4, 4), (K, 3), (K, 3), symmetric (K,) -> (K,).

    ``symmetric``: bool (continuous or none) or the folds of ``symmetry_folds``. Continuous: the maximum over
    ``pred_sRT @ Ry(2 pi k / 20)``, k = 0..19 (starting at 0), as the protocol has it; N-fold: the maximum
    over ``pred_sRT @ Ry(2 pi k / N)``, k = 0..N-1.
    """
    pred_sRT, gt_sRT, folds = _check_pairs(pred_sRT, gt_sRT, symmetric)
    k = len(pred_sRT)
    pred_size = _arr("pred_size", pred_size, (3,), "(K, 3)")
    gt_size = _arr("gt_size", gt_size, (3,), "(K, 3)")
    if pred_size.shape != (k, 3) or gt_size.shape != (k, 3):
        raise ValueError(f"pred_size and gt_size must be ({k}, 3), got {pred_size.shape} and {gt_size.shape}")
    gt_corners = box_corners_camera(gt_sRT, gt_size)
    out = iou_3d(pred_sRT, gt_sRT, pred_size, gt_size, formula)
    for n in np.unique(folds):
        if n == 1:
            continue
        steps = N_SYMMETRY_ROTATIONS if n == 0 else int(n)
        s = np.nonzero(folds == n)[0]
        rots = y_rotation(2 * np.pi * np.arange(steps) / steps)  # (R, 4, 4)
        rotated = np.matmul(pred_sRT[s, None], rots[None])  # (S, R, 4, 4)
        corners = box_corners_camera(rotated, pred_size[s, None, :])  # (S, R, 8, 3)
        ious = _iou_from_corners(corners, gt_corners[s, None], formula)  # (S, R)
        out[s] = np.fmax.reduce(ious, axis=1, initial=0.0)
    return out


def pose_errors(pred_sRT: np.ndarray, gt_sRT: np.ndarray, symmetric: np.ndarray) -> np.ndarray:
    """Rotation (degrees) and translation (cm) errors of K pairs: (K, 4, 4), (K, 4, 4), (K,) -> (K, 2).

    ``R = M / cbrt(det M)``; continuous pairs: the angle between the y axes; N-fold pairs: the least angle of
    ``R1 Ry(2 pi k / N) R2^T`` over k; others: the angle of ``R1 R2^T``; shift = ``||t1 - t2|| * 100``.
    ``symmetric`` as in ``symmetric_iou_3d``. Degenerate poses (det 0) give NaN, which never passes.
    """
    pred_sRT, gt_sRT, folds = _check_pairs(pred_sRT, gt_sRT, symmetric)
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


# ---------------------------------------------------------------- matching and AP

def match_by_iou(ious: np.ndarray, pred_class_ids: np.ndarray, gt_class_ids: np.ndarray,
                 thresholds: Sequence[float] = IOU_THRESHOLDS) -> tuple[np.ndarray, np.ndarray]:
    """Greedy 3D-IoU matching for every threshold at once.

    ious: (M, N) with the M predictions already in descending score order; class ids (M,), (N,).
    For each prediction in order, GTs by descending IoU: skip a matched GT; stop at the first IoU
    below the threshold; skip another class; match when IoU > threshold (strictly).
    Returns pred_match (T, M) and gt_match (T, N): the matched index, or -1.
    """
    ious = np.asarray(ious)
    pred_class_ids, gt_class_ids = np.asarray(pred_class_ids), np.asarray(gt_class_ids)
    if ious.ndim != 2 or pred_class_ids.shape != ious.shape[:1] or gt_class_ids.shape != ious.shape[1:]:
        raise ValueError(f"ious must be (M, N) with pred_class_ids (M,) and gt_class_ids (N,), got {ious.shape}, "
                         f"{pred_class_ids.shape} and {gt_class_ids.shape}")
    thr = np.asarray(thresholds, dtype=np.float64)
    m, n = ious.shape
    pred_match = np.full((len(thr), m), -1, dtype=np.int64)
    gt_match = np.full((len(thr), n), -1, dtype=np.int64)
    for i in range(m):
        active = np.ones(len(thr), dtype=bool)
        for j in np.argsort(ious[i])[::-1]:
            v = float(ious[i, j])
            free = gt_match[:, j] < 0
            active &= ~(free & (v < thr))  # the first free GT below the threshold ends the search
            if pred_class_ids[i] != gt_class_ids[j]:
                continue
            hit = active & free & (v > thr)
            pred_match[hit, i] = j
            gt_match[hit, j] = i
            active &= ~hit
            if not active.any():
                break
    return pred_match, gt_match


def match_by_pose(errors: np.ndarray, pred_class_ids: np.ndarray, gt_class_ids: np.ndarray,
                  degree_thresholds: Sequence[float] = DEGREE_THRESHOLDS,
                  shift_thresholds: Sequence[float] = SHIFT_THRESHOLDS) -> tuple[np.ndarray, np.ndarray]:
    """Greedy pose matching for every (degree, cm) pair at once.

    errors: (M, N, 2) = (degrees, cm), predictions in descending score order; class ids (M,), (N,).
    For each prediction, GTs by ascending degree + cm: skip matched or other-class GTs; skip
    when degree > d or cm > m; else match (so errors equal to a threshold pass).
    Returns pred_match (D, S, M) and gt_match (D, S, N): the matched index, or -1.
    """
    errors = np.asarray(errors, dtype=np.float64)
    pred_class_ids, gt_class_ids = np.asarray(pred_class_ids), np.asarray(gt_class_ids)
    if errors.ndim != 3 or errors.shape[2] != 2 or pred_class_ids.shape != errors.shape[:1] \
            or gt_class_ids.shape != errors.shape[1:2]:
        raise ValueError(f"errors must be (M, N, 2) with pred_class_ids (M,) and gt_class_ids (N,), got "
                         f"{errors.shape}, {pred_class_ids.shape} and {gt_class_ids.shape}")
    d = np.asarray(degree_thresholds, dtype=np.float64)
    s = np.asarray(shift_thresholds, dtype=np.float64)
    m, n, _ = errors.shape
    # thresholds between two consecutive error values pass the same pairs, so match once per such class and
    # spread the result: class k of an axis holds the thresholds with k of its sorted error values at or below
    d_cls, d_rep = _threshold_classes(errors[:, :, 0], d)
    s_cls, s_rep = _threshold_classes(errors[:, :, 1], s)
    pred_match = np.full((len(d_rep), len(s_rep), m), -1, dtype=np.int64)
    gt_match = np.full((len(d_rep), len(s_rep), n), -1, dtype=np.int64)
    deg_ok = errors[:, :, 0, None] <= d_rep  # (M, N, D'); NaN fails
    cm_ok = errors[:, :, 1, None] <= s_rep  # (M, N, S')
    for i in range(m):
        active = np.ones((len(d_rep), len(s_rep)), dtype=bool)
        for j in np.argsort(errors[i].sum(axis=-1)):
            if pred_class_ids[i] != gt_class_ids[j]:
                continue
            hit = active & (gt_match[:, :, j] < 0) & deg_ok[i, j][:, None] & cm_ok[i, j][None, :]
            pred_match[hit, i] = j
            gt_match[hit, j] = i
            active &= ~hit
            if not active.any():
                break
    return pred_match[d_cls][:, s_cls], gt_match[d_cls][:, s_cls]


def _threshold_classes(values: np.ndarray, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each threshold's class (T,), the number of distinct ``values`` (NaN never passes) at or below it, and one
    threshold per class that passes the same values (K,): -inf for none, else the largest value of the class."""
    v = np.unique(values[~np.isnan(values)])
    cls = np.searchsorted(v, thresholds, side="right")
    used = np.unique(cls)
    rep = np.where(used > 0, v[np.maximum(used - 1, 0)] if len(v) else 0.0, -np.inf)
    return np.searchsorted(used, cls), rep


def average_precision(matched: np.ndarray, scores: np.ndarray, n_gt: int) -> np.ndarray:
    """VOC-style AP of predictions pooled over images, for many thresholds at once.

    matched: (..., P) bool (prediction p is a true positive at that threshold); scores (P,);
    n_gt: number of GTs. Predictions by descending score; precision = cumsum(TP) / rank, recall =
    cumsum(TP) / n_gt (float32); padded with 0 / (0, 1); precision made non-increasing from the
    right; AP = sum over recall steps of step x precision. Returns (...); 0 where n_gt == 0.
    """
    matched = np.asarray(matched, dtype=bool)
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 1 or matched.shape[-1:] != scores.shape:
        raise ValueError(f"matched must be (..., P) and scores (P,), got {matched.shape} and {scores.shape}")
    if n_gt <= 0:
        return np.zeros(matched.shape[:-1])
    order = np.argsort(scores)[::-1]
    tp = np.cumsum(matched[..., order], axis=-1)
    precision = tp / np.arange(1, len(scores) + 1)
    recall = tp.astype(np.float32) / n_gt
    lead = matched.shape[:-1]
    precision = np.concatenate([np.zeros(lead + (1,)), precision, np.zeros(lead + (1,))], axis=-1)
    recall = np.concatenate([np.zeros(lead + (1,)), recall.astype(np.float64), np.ones(lead + (1,))], axis=-1)
    precision = np.maximum.accumulate(precision[..., ::-1], axis=-1)[..., ::-1]
    return ((recall[..., 1:] - recall[..., :-1]) * precision[..., 1:]).sum(axis=-1)


# ---------------------------------------------------------------- results and the whole protocol

def check_result(result: Mapping) -> dict[str, np.ndarray]:
    """Validates one image's results dict and returns its arrays (shapes below; empty arrays allowed).

    gt_class_ids (N,), gt_bboxes (N, 4), gt_RTs (N, 4, 4), gt_scales (N, 3), gt_handle_visibility
    (N,), pred_class_ids (M,), pred_bboxes (M, 4), pred_scores (M,), pred_RTs (M, 4, 4),
    pred_scales (M, 3). Raises ValueError ("missing key '...'" or "'...' has shape ...").
    """
    if not isinstance(result, Mapping):
        raise ValueError(f"a results entry must be a dict, got {type(result).__name__}")
    for key in RESULT_KEYS:
        if key not in result:
            raise ValueError(f"missing key '{key}'")
    out: dict[str, np.ndarray] = {}
    n = np.asarray(result["gt_class_ids"]).reshape(-1).shape[0] if np.ndim(result["gt_class_ids"]) <= 1 else -1
    m = np.asarray(result["pred_class_ids"]).reshape(-1).shape[0] if np.ndim(result["pred_class_ids"]) <= 1 else -1
    spec = {"gt_class_ids": ("N", ()), "gt_bboxes": ("N", (4,)), "gt_RTs": ("N", (4, 4)), "gt_scales": ("N", (3,)),
            "gt_handle_visibility": ("N", ()), "pred_class_ids": ("M", ()), "pred_bboxes": ("M", (4,)),
            "pred_scores": ("M", ()), "pred_RTs": ("M", (4, 4)), "pred_scales": ("M", (3,))}
    for key, (dim, tail) in spec.items():
        count = n if dim == "N" else m
        try:
            a = np.asarray(result[key])
        except (ValueError, TypeError):
            a = None
        expected = "(" + ", ".join([dim] + [str(t) for t in tail]) + ")"
        if a is None or count < 0 or a.dtype == object or not (np.issubdtype(a.dtype, np.number)
                                                               or a.dtype == bool):
            raise ValueError(f"'{key}' is not a numeric array of shape {expected}")
        if a.size == 0 and count == 0:
            a = a.reshape((0,) + tail)
        if a.shape != (count,) + tail:
            raise ValueError(f"'{key}' has shape {a.shape}, expected {expected} with {dim} = {count}")
        out[key] = a
    for key in ("gt_class_ids", "pred_class_ids", "gt_handle_visibility"):
        if not np.array_equal(out[key], np.round(out[key])):
            raise ValueError(f"'{key}' must hold integers")
        out[key] = out[key].astype(np.int64)
    for key in ("gt_RTs", "pred_RTs", "gt_scales", "pred_scales", "pred_scores"):
        out[key] = out[key].astype(np.float64)
    for key in ("gt_RTs", "pred_RTs"):
        if len(out[key]) and not (np.abs(out[key][:, 3] - [0.0, 0.0, 0.0, 1.0]) <= 1e-8).all():
            raise ValueError(f"'{key}' must have [0, 0, 0, 1] as last row")
    return out


@dataclass(frozen=True)
class NOCSMetrics:
    """AP of the protocol for one IoU formula: per class (rows in ``classes`` order) and the mean.

    iou_ap (K, T) over ``iou_thresholds``; pose_ap (K, D, S) over ``degree_thresholds`` x
    ``shift_thresholds`` (the last entries 360 deg / 100 cm stand for "any"); n_gt (K,) GTs per
    class; n_gt_pose (K,) GTs that entered pose matching (matched at IoU 0.1); K = len(classes).
    """

    formula: str
    iou_thresholds: np.ndarray
    degree_thresholds: np.ndarray
    shift_thresholds: np.ndarray
    iou_ap: np.ndarray
    pose_ap: np.ndarray
    n_gt: np.ndarray
    n_gt_pose: np.ndarray
    n_images: int
    classes: tuple[str, ...] = field(default=NOCS.names)

    @property
    def mean_iou_ap(self) -> np.ndarray:
        """(T,) plain mean of the per-class APs."""
        return self.iou_ap.mean(axis=0)

    @property
    def mean_pose_ap(self) -> np.ndarray:
        """(D, S) plain mean of the per-class APs."""
        return self.pose_ap.mean(axis=0)

    def _index(self, grid: np.ndarray, value: float, what: str) -> int:
        hits = np.nonzero(np.isclose(grid, value, rtol=0, atol=1e-9))[0]
        if not len(hits):
            raise ValueError(f"{what} threshold {value} is not in the grid")
        return int(hits[0])

    def summary(self, class_name: str | None = None) -> dict[str, float]:
        """The reported keys (``SUMMARY_KEYS``) as fractions: of the mean, or of one class."""
        if class_name is None:
            iou, pose = self.mean_iou_ap, self.mean_pose_ap
        else:
            if class_name not in self.classes:
                raise ValueError(f"unknown class {class_name!r} (expected one of {self.classes})")
            c = self.classes.index(class_name)
            iou, pose = self.iou_ap[c], self.pose_ap[c]
        out = {key: float(iou[self._index(self.iou_thresholds, v, "IoU")]) for key, v in _SUMMARY_IOU.items()}
        for key, (deg, cm) in _SUMMARY_POSE.items():
            out[key] = float(pose[self._index(self.degree_thresholds, deg, "degree"),
                                  self._index(self.shift_thresholds, cm, "shift")])
        return {key: out[key] for key in SUMMARY_KEYS}

    def iou_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """AP vs 3D IoU threshold: thresholds (T,), AP (K + 1, T) (the classes, then the mean)."""
        return self.iou_thresholds, np.vstack([self.iou_ap, self.mean_iou_ap])

    def rotation_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """AP vs rotation threshold at any shift: degrees (D-1,) without the 360, AP (K + 1, D-1)."""
        ap = np.vstack([self.pose_ap[:, :-1, -1], self.mean_pose_ap[None, :-1, -1]])
        return self.degree_thresholds[:-1], ap

    def translation_curve(self) -> tuple[np.ndarray, np.ndarray]:
        """AP vs translation threshold at any rotation: cm (S-1,) without the 100, AP (K + 1, S-1)."""
        ap = np.vstack([self.pose_ap[:, -1, :-1], self.mean_pose_ap[None, -1, :-1]])
        return self.shift_thresholds[:-1], ap


def evaluate(results: Sequence[Mapping], formulas: Sequence[str] = FORMULAS,
             iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
             degree_thresholds: Sequence[float] = DEGREE_THRESHOLDS,
             shift_thresholds: Sequence[float] = SHIFT_THRESHOLDS,
             pose_iou_threshold: float = POSE_IOU_THRESHOLD, use_matches_for_pose: bool = True,
             categories: CategorySet = NOCS) -> dict[str, NOCSMetrics]:
    """The whole protocol over a list of per-image results dicts (see :func:`check_result`); class id k + 1 is
    ``categories``' k-th category, whose symmetry the matching uses (``symmetry_folds``).

    Returns {formula: NOCSMetrics} for each of ``formulas`` ("published", "corrected"). Pose
    errors do not depend on the formula, but the IoU-0.1 matches that select the pose pairs do.
    """
    for f in formulas:
        _bounds(np.zeros((8, 3)), f)
    iou_thr = np.asarray(iou_thresholds, dtype=np.float64)
    deg_thr = np.asarray(degree_thresholds, dtype=np.float64)
    shift_thr = np.asarray(shift_thresholds, dtype=np.float64)
    pose_idx = np.nonzero(np.isclose(iou_thr, pose_iou_threshold, rtol=0, atol=1e-12))[0]
    if use_matches_for_pose and not len(pose_idx):
        raise ValueError(f"pose_iou_threshold {pose_iou_threshold} must be one of iou_thresholds")
    checked = []
    for k, r in enumerate(results):
        try:
            checked.append(check_result(r))
        except ValueError as e:
            raise ValueError(f"results entry {k}: {e}") from None

    # groups: one per (image, class) with both lists; pairs laid out as contiguous M x N blocks
    n_cls = len(categories)
    groups = []  # (class index, preds in score order, gts, offset)
    n_gt = np.zeros(n_cls, dtype=np.int64)
    pi_parts, gj_parts, img_parts = [], [], []
    offset = 0
    for k, r in enumerate(checked):
        gcls, pcls = r["gt_class_ids"], r["pred_class_ids"]
        for c in range(n_cls):
            gts = np.nonzero(gcls == c + 1)[0]
            preds = np.nonzero(pcls == c + 1)[0]
            n_gt[c] += len(gts)
            if len(preds) == 0 and len(gts) == 0:
                continue
            preds = preds[np.argsort(r["pred_scores"][preds])[::-1]]
            groups.append((c, k, preds, gts, offset))
            if len(preds) and len(gts):
                pi_parts.append(np.repeat(preds, len(gts)))
                gj_parts.append(np.tile(gts, len(preds)))
                img_parts.append(np.full(len(preds) * len(gts), k))
                offset += len(preds) * len(gts)

    ious: dict[str, np.ndarray] = {f: np.zeros(0, dtype=np.float32) for f in formulas}
    errors = np.zeros((0, 2))
    if offset:
        pi, gj, img = np.concatenate(pi_parts), np.concatenate(gj_parts), np.concatenate(img_parts)
        starts_pred = np.cumsum([0] + [len(r["pred_class_ids"]) for r in checked])
        starts_gt = np.cumsum([0] + [len(r["gt_class_ids"]) for r in checked])
        cat = {key: np.concatenate([r[key] for r in checked]) for key in
               ("pred_RTs", "pred_scales", "gt_RTs", "gt_scales", "gt_class_ids", "gt_handle_visibility")}
        p, g = starts_pred[img] + pi, starts_gt[img] + gj
        sym = symmetry_folds(cat["gt_class_ids"][g], cat["gt_handle_visibility"][g], categories)
        for f in formulas:
            ious[f] = symmetric_iou_3d(cat["pred_RTs"][p], cat["gt_RTs"][g], cat["pred_scales"][p],
                                       cat["gt_scales"][g], sym, f).astype(np.float32)
        errors = pose_errors(cat["pred_RTs"][p], cat["gt_RTs"][g], sym)

    # the (image, class) groups of one prediction and one GT, most of them, matched at once: the prediction takes
    # the GT at an IoU threshold where its IoU exceeds it, and at a pose threshold where both errors pass
    single = np.array([len(g[2]) == 1 and len(g[3]) == 1 for g in groups], dtype=bool)
    single_off = np.array([g[4] for g, one in zip(groups, single) if one], dtype=np.int64)
    err1 = errors[single_off]  # (G1, 2)
    pose_ok1 = (err1[:, 0, None] <= deg_thr)[:, :, None] & (err1[:, 1, None] <= shift_thr)[:, None, :]  # (G1, D, S)
    row1 = np.cumsum(single) - 1  # a single group's row in those arrays

    out = {}
    for f in formulas:
        iou_matched = [[] for _ in range(n_cls)]
        iou_scores = [[] for _ in range(n_cls)]
        pose_matched = [[] for _ in range(n_cls)]
        pose_scores = [[] for _ in range(n_cls)]
        n_gt_pose = np.zeros(n_cls, dtype=np.int64)
        iou_hit1 = ious[f][single_off][:, None] > iou_thr  # (G1, T)
        sel1 = iou_hit1[:, pose_idx[0]] if use_matches_for_pose else np.ones(len(single_off), dtype=bool)
        for gi, (c, k, preds, gts, off) in enumerate(groups):
            m, n = len(preds), len(gts)
            if single[gi]:
                r, score = row1[gi], checked[k]["pred_scores"][preds]
                iou_matched[c].append(iou_hit1[r][:, None])
                iou_scores[c].append(score)
                if sel1[r]:
                    n_gt_pose[c] += 1
                    pose_matched[c].append(pose_ok1[r][..., None])
                    pose_scores[c].append(score)
                continue
            block = ious[f][off:off + m * n].reshape(m, n)
            err = errors[off:off + m * n].reshape(m, n, 2)
            ones_p, ones_g = np.full(m, c), np.full(n, c)
            pm, gm = match_by_iou(block, ones_p, ones_g, iou_thr)
            scores = checked[k]["pred_scores"][preds]
            iou_matched[c].append(pm > -1)
            iou_scores[c].append(scores)
            if use_matches_for_pose:
                psel, gsel = pm[pose_idx[0]] > -1, gm[pose_idx[0]] > -1
            else:
                psel, gsel = np.ones(m, dtype=bool), np.ones(n, dtype=bool)
            n_gt_pose[c] += int(gsel.sum())
            if psel.any():
                sub = err[psel][:, gsel]
                ppm, _ = match_by_pose(sub, ones_p[psel], ones_g[gsel], deg_thr, shift_thr)
                pose_matched[c].append(ppm > -1)
                pose_scores[c].append(scores[psel])
        iou_ap = np.zeros((n_cls, len(iou_thr)))
        pose_ap = np.zeros((n_cls, len(deg_thr), len(shift_thr)))
        for c in range(n_cls):
            if iou_matched[c]:
                iou_ap[c] = average_precision(np.concatenate(iou_matched[c], axis=-1),
                                              np.concatenate(iou_scores[c]), int(n_gt[c]))
            if pose_matched[c]:
                pose_ap[c] = average_precision(np.concatenate(pose_matched[c], axis=-1),
                                               np.concatenate(pose_scores[c]), int(n_gt_pose[c]))
        out[f] = NOCSMetrics(f, iou_thr.copy(), deg_thr.copy(), shift_thr.copy(), iou_ap, pose_ap, n_gt.copy(),
                             n_gt_pose, len(checked), categories.names)
    return out


# ---------------------------------------------------------------- reconstruction

def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Chamfer distance of point sets a (N, 3) and b (M, 3), NOCS units squared.

    ``mean_i min_j |a_i - b_j|^2 + mean_j min_i |a_i - b_j|^2`` (SPD's CD; papers report it x 1e3,
    i.e. "x 1e-3" units).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or b.ndim != 2 or b.shape[1] != 3 or not len(a) or not len(b):
        raise ValueError(f"a and b must have shapes (N, 3) and (M, 3) with N, M > 0, got {a.shape} and {b.shape}")
    from scipy.spatial import cKDTree  # here: scipy.spatial costs a fifth of a second to import

    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(np.mean(da ** 2) + np.mean(db ** 2))
