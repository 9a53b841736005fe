"""Greedy matching of predictions to ground truth, per threshold, and average precision (the NOCS protocol).

Matching follows the reference code: predictions in descending score order, each GT matched once, a match
strictly above (IoU) or below (pose errors) the threshold; every threshold of a grid at once. AP is the
area under the precision-recall curve as the reference computes it. docs/evaluation.md gives the protocol.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

IOU_THRESHOLDS: tuple[float, ...] = tuple(i / 100 for i in range(101))
DEGREE_THRESHOLDS: tuple[float, ...] = tuple(float(d) for d in range(61)) + (360.0,)
SHIFT_THRESHOLDS: tuple[float, ...] = tuple(i / 2 for i in range(21)) + (100.0,)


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
