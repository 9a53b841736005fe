"""The NOCS evaluation protocol (as in the NOCS / SPD code behind every paper's tables): results -> AP.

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
   (``matching.match_by_iou``); pose matching (``matching.match_by_pose``) among the predictions and GTs
   matched at IoU 0.1 (``use_matches_for_pose``), so GTs missed at IoU 0.1 do not count in the
   pose recall (as in the reference).
4. AP per class over all images (``matching.average_precision``); the mean is the plain mean of the
   per-class APs (of the set's K classes). A class without any GT gets AP 0 (the reference gives 0
   without predictions and NaN with some).

Faithfulness details: pairwise IoUs are stored in float32 before matching and recalls are
float32, as in the reference; thresholds are ``i / 100``, ``i / 2`` exactly (a strict ``>``
compares against them). Everything else is computed in float64, batched over all pairs of a
dataset; only the greedy matching loops over predictions and GTs of one image and class
(vectorised over all thresholds at once).

Written by :func:`evaluate_results`: JSON of fractions in [0, 1] (not percentages),
``{"published": {key: AP}, "corrected": {key: AP}, "per_class": {class: {key: AP (published)}},
"images": n}`` with the keys of ``SUMMARY_KEYS``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import UserError
from common.fileio import atomic_write_text
from datagen.categories import NOCS, CategorySet
from pipelines.evaluation.iou import FORMULAS, check_formula, symmetric_iou_3d
from pipelines.evaluation.matching import (
    DEGREE_THRESHOLDS,
    IOU_THRESHOLDS,
    SHIFT_THRESHOLDS,
    average_precision,
    match_by_iou,
    match_by_pose,
)
from pipelines.evaluation.results import check_result, load_results
from pipelines.pose.geometry import pose_errors

POSE_IOU_THRESHOLD = 0.1
SUMMARY_KEYS: tuple[str, ...] = ("3D25", "3D50", "3D75", "5deg2cm", "5deg5cm", "5deg10cm", "10deg2cm", "10deg5cm",
                                 "10deg10cm")
_SUMMARY_IOU = {"3D25": 0.25, "3D50": 0.5, "3D75": 0.75}
_SUMMARY_POSE = {"5deg2cm": (5, 2), "5deg5cm": (5, 5), "5deg10cm": (5, 10), "10deg2cm": (10, 2),
                 "10deg5cm": (10, 5), "10deg10cm": (10, 10)}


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
        check_formula(f)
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


def metrics_json(metrics: Mapping[str, NOCSMetrics]) -> dict[str, Any]:
    """{"published", "corrected", "per_class", "images"} from :func:`evaluate`'s output."""
    pub = metrics["published"]
    return {"published": pub.summary(), "corrected": metrics["corrected"].summary(),
            "per_class": {c: pub.summary(c) for c in pub.classes}, "images": int(pub.n_images)}


def evaluate_results(results_dir: str | Path, out_json: str | Path, categories: CategorySet = NOCS) -> dict[str, Any]:
    """Loads ``results_dir``, runs the protocol with both IoU formulas (class id k + 1 = ``categories``' k-th)
    and writes ``out_json`` atomically.

    Returns the dict written (see the module docstring).
    """
    results = load_results(results_dir)
    top = max((int(np.max(r["gt_class_ids"], initial=0)) for r in results), default=0)
    if top > len(categories):
        raise UserError(f"{results_dir}: ground truth of class id {top}, but the category set has {len(categories)} "
                        f"([{', '.join(categories.names)}]); give --config of the run that made the results")
    summary = metrics_json(evaluate(results, formulas=("published", "corrected"), categories=categories))
    atomic_write_text(out_json, json.dumps(summary, indent=2) + "\n")
    return summary
