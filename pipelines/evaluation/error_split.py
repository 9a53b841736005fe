"""Where poses go wrong, per category: rotation, translation and size errors, and scale failures.

Pairs. Each prediction is paired with the ground-truth instance of its class whose 2D box it
overlaps most (box IoU >= 0.5, each instance used once, predictions by descending score). With
ground-truth masks the predictions are the ground-truth instances, so each finds its own.

Errors of a pair (``metrics.pose_errors``): rotation in degrees (about the symmetry axis only for
bottle, bowl, can and mugs whose handle is hidden), translation in cm, and the size ratio
``s_p |size_p| / (s_g |size_g|)``, predicted over true box diagonal, with s = cbrt(det(sR)) and
size the NOCS box extents (``pred_scales`` / ``gt_scales``).

Scale failure: a pair whose size ratio is outside [1/2, 2], i.e. a drawn box more than twice (or
less than half) the size of its object. A collapsed NOCS estimate (all points near the centre)
makes Umeyama's scale blow up this way.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from datagen.categories import NOCS, CategorySet
from pipelines.evaluation.protocol import symmetry_folds
from pipelines.evaluation.results import check_result
from pipelines.pose.geometry import pose_errors

FAILURE_RATIO = 2.0
MIN_BOX_IOU = 0.5


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (M, N) of boxes a (M, 4) and b (N, 4), [y1, x1, y2, x2] in pixels."""
    a, b = np.asarray(a, np.float64).reshape(-1, 4), np.asarray(b, np.float64).reshape(-1, 4)
    y1 = np.maximum(a[:, None, 0], b[None, :, 0])
    x1 = np.maximum(a[:, None, 1], b[None, :, 1])
    y2 = np.minimum(a[:, None, 2], b[None, :, 2])
    x2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(y2 - y1, 0, None) * np.clip(x2 - x1, 0, None)
    area = lambda c: (c[:, 2] - c[:, 0]) * (c[:, 3] - c[:, 1])  # noqa: E731
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def pair_predictions(r: Mapping) -> list[tuple[int, int]]:
    """(prediction, ground truth) index pairs of one image's checked results (see the module docstring)."""
    iou = box_iou(r["pred_bboxes"], r["gt_bboxes"])
    used: set[int] = set()
    pairs = []
    for p in np.argsort(-r["pred_scores"], kind="stable"):
        same = np.flatnonzero(r["gt_class_ids"] == r["pred_class_ids"][p])
        free = [g for g in same if g not in used and iou[p, g] >= MIN_BOX_IOU]
        if free:
            g = max(free, key=lambda g: iou[p, g])
            used.add(g)
            pairs.append((int(p), int(g)))
    return pairs


@dataclass(frozen=True)
class CategoryErrors:
    pairs: int
    rotation_deg: float  # medians over the pairs (nan when none)
    translation_cm: float
    size_ratio: float
    scale_failures: int


def error_split(results: Sequence[Mapping], categories: CategorySet = NOCS) -> dict[str, CategoryErrors]:
    """Per-category medians of the pairs' errors and their scale failures, over every image of ``results``."""
    per: dict[int, list[tuple[float, float, float]]] = {c: [] for c in range(1, len(categories) + 1)}
    for res in results:
        r = check_result(res)
        pairs = pair_predictions(r)
        if not pairs:
            continue
        p_idx, g_idx = (np.array(v) for v in zip(*pairs))
        sym = symmetry_folds(r["gt_class_ids"][g_idx], r["gt_handle_visibility"][g_idx], categories)
        err = pose_errors(r["pred_RTs"][p_idx], r["gt_RTs"][g_idx], sym)  # (K, 2) degrees, cm
        s_p = np.cbrt(np.linalg.det(r["pred_RTs"][p_idx, :3, :3]))
        s_g = np.cbrt(np.linalg.det(r["gt_RTs"][g_idx, :3, :3]))
        ratio = s_p * np.linalg.norm(r["pred_scales"][p_idx], axis=1) / np.maximum(
            s_g * np.linalg.norm(r["gt_scales"][g_idx], axis=1), 1e-12)
        for c, e, q in zip(r["gt_class_ids"][g_idx], err, ratio):
            if int(c) in per:
                per[int(c)].append((float(e[0]), float(e[1]), float(q)))
    out = {}
    for c, name in enumerate(categories.names, start=1):
        v = np.array(per[c]).reshape(-1, 3)
        med = np.median(v, axis=0) if len(v) else np.full(3, np.nan)
        fails = int(((v[:, 2] > FAILURE_RATIO) | (v[:, 2] < 1 / FAILURE_RATIO)).sum()) if len(v) else 0
        out[name] = CategoryErrors(len(v), float(med[0]), float(med[1]), float(med[2]), fails)
    return out


def as_json(split: dict[str, CategoryErrors]) -> dict:
    return {c: {"pairs": e.pairs, "rotation_deg": e.rotation_deg, "translation_cm": e.translation_cm,
                "size_ratio": e.size_ratio, "scale_failures": e.scale_failures} for c, e in split.items()}
