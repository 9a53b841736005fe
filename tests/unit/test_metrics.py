"""The NOCS protocol (pipelines.evaluation: protocol, iou, matching) against known answers and loop references.

The references below are written from docs/evaluation.md, one pair / threshold at a time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from datagen.categories import CATEGORIES, CLASS_IDS
from pipelines.evaluation.chamfer import chamfer_distance
from pipelines.evaluation.iou import iou_3d, symmetric_iou_3d
from pipelines.evaluation.matching import (
    DEGREE_THRESHOLDS,
    IOU_THRESHOLDS,
    SHIFT_THRESHOLDS,
    average_precision,
    match_by_iou,
    match_by_pose,
)
from pipelines.evaluation.protocol import SUMMARY_KEYS, evaluate, is_symmetric
from pipelines.evaluation.results import check_result
from pipelines.pose.geometry import box_corners, pose_errors, y_rotation

SYM_NAMES = ("bottle", "bowl", "can")


# ------------------------------------------------------------------ loop-based references

def ref_corners(size, sRT):
    """(3, 8) corners of +-size/2, transformed (columns are corners)."""
    cols = []
    for sx, sy, sz in [(1, 1, 1), (1, 1, -1), (-1, 1, 1), (-1, 1, -1), (1, -1, 1), (1, -1, -1), (-1, -1, 1),
                       (-1, -1, -1)]:
        p = np.array([sx * size[0] / 2, sy * size[1] / 2, sz * size[2] / 2, 1.0])
        q = sRT @ p
        cols.append(q[:3] / q[3])
    return np.array(cols).T


def ref_iou(sRT1, sRT2, size1, size2, formula):
    b1, b2 = ref_corners(size1, sRT1), ref_corners(size2, sRT2)
    axis = 0 if formula == "published" else 1  # published: amax over axis 0 of the (3, 8) array
    hi1, lo1, hi2, lo2 = b1.max(axis), b1.min(axis), b2.max(axis), b2.min(axis)
    omin, omax = np.maximum(lo1, lo2), np.minimum(hi1, hi2)
    inter = 0.0 if np.min(omax - omin) < 0 else np.prod(omax - omin)
    return inter / (np.prod(hi1 - lo1) + np.prod(hi2 - lo2) - inter)


def ref_ry(theta):
    return np.array([[math.cos(theta), 0, math.sin(theta), 0], [0, 1, 0, 0], [-math.sin(theta), 0, math.cos(theta), 0],
                     [0, 0, 0, 1]])


def ref_sym(name, handle):
    return name in SYM_NAMES or (name == "mug" and handle == 0)


def ref_protocol_iou(sRT1, sRT2, size1, size2, name, handle, formula):
    if not ref_sym(name, handle):
        return ref_iou(sRT1, sRT2, size1, size2, formula)
    best = 0.0
    for k in range(20):
        best = max(best, ref_iou(sRT1 @ ref_ry(2 * math.pi * k / 20), sRT2, size1, size2, formula))
    return best


def ref_errors(sRT1, sRT2, name, handle):
    r1 = sRT1[:3, :3] / np.cbrt(np.linalg.det(sRT1[:3, :3]))
    r2 = sRT2[:3, :3] / np.cbrt(np.linalg.det(sRT2[:3, :3]))
    if ref_sym(name, handle):
        y1, y2 = r1 @ [0, 1, 0], r2 @ [0, 1, 0]
        cos = y1 @ y2 / (np.linalg.norm(y1) * np.linalg.norm(y2))
    else:
        cos = (np.trace(r1 @ r2.T) - 1) / 2
    return math.degrees(math.acos(min(1.0, max(-1.0, cos)))), np.linalg.norm(sRT1[:3, 3] - sRT2[:3, 3]) * 100


def ref_match_iou(ious, pcls, gcls, thr):
    gt_match, pred_match = [-1] * ious.shape[1], [-1] * ious.shape[0]
    for i in range(ious.shape[0]):
        for j in sorted(range(ious.shape[1]), key=lambda j: -ious[i, j]):
            if gt_match[j] > -1:
                continue
            if ious[i, j] < thr:
                break
            if pcls[i] != gcls[j]:
                continue
            if ious[i, j] > thr:
                gt_match[j], pred_match[i] = i, j
                break
    return pred_match, gt_match


def ref_match_pose(err, pcls, gcls, d, s):
    gt_match, pred_match = [-1] * err.shape[1], [-1] * err.shape[0]
    for i in range(err.shape[0]):
        # a NaN error (a degenerate pose) sorts last and passes no threshold
        for j in sorted(range(err.shape[1]), key=lambda j: np.nan_to_num(err[i, j, 0] + err[i, j, 1], nan=np.inf)):
            if gt_match[j] > -1 or pcls[i] != gcls[j]:
                continue
            if not (err[i, j, 0] <= d and err[i, j, 1] <= s):
                continue
            gt_match[j], pred_match[i] = i, j
            break
    return pred_match, gt_match


def ref_ap(matched, scores, n_gt):
    order = sorted(range(len(scores)), key=lambda k: -scores[k])
    tp, prec, rec = 0, [0.0], [0.0]
    for rank, k in enumerate(order, 1):
        tp += bool(matched[k])
        prec.append(tp / rank)
        rec.append(tp / n_gt)
    prec.append(0.0)
    rec.append(1.0)
    for i in range(len(prec) - 2, -1, -1):
        prec[i] = max(prec[i], prec[i + 1])
    return sum((rec[i] - rec[i - 1]) * prec[i] for i in range(1, len(rec)) if rec[i] != rec[i - 1])


def ref_evaluate(results, formula):
    """The whole protocol, one class / image / threshold at a time. Returns (iou_ap (6, T), pose_ap (6, D, S))."""
    n_iou, n_d, n_s = len(IOU_THRESHOLDS), len(DEGREE_THRESHOLDS), len(SHIFT_THRESHOLDS)
    iou_ap, pose_ap = np.zeros((6, n_iou)), np.zeros((6, n_d, n_s))
    for c, name in enumerate(CATEGORIES):
        iou_m, iou_s, n_gt = [[] for _ in range(n_iou)], [], 0
        pose_m, pose_s, n_gt_pose = [[[] for _ in range(n_s)] for _ in range(n_d)], [], 0
        for r in results:
            g = [j for j in range(len(r["gt_class_ids"])) if r["gt_class_ids"][j] == c + 1]
            p = [i for i in range(len(r["pred_class_ids"])) if r["pred_class_ids"][i] == c + 1]
            p = sorted(p, key=lambda i: -r["pred_scores"][i])
            n_gt += len(g)
            ious = np.array([[ref_protocol_iou(r["pred_RTs"][i], r["gt_RTs"][j], r["pred_scales"][i], r["gt_scales"][j],
                                               name, r["gt_handle_visibility"][j], formula) for j in g] for i in p])
            ious = ious.reshape(len(p), len(g))
            for t, thr in enumerate(IOU_THRESHOLDS):
                pm, gm = ref_match_iou(ious, [c] * len(p), [c] * len(g), thr)
                iou_m[t] += [x > -1 for x in pm]
                if t == 10:  # IoU 0.1: the pairs that enter pose matching
                    pp = [p[k] for k in range(len(p)) if pm[k] > -1]
                    gg = [g[k] for k in range(len(g)) if gm[k] > -1]
            iou_s += [r["pred_scores"][i] for i in p]
            n_gt_pose += len(gg)
            err = np.array([[ref_errors(r["pred_RTs"][i], r["gt_RTs"][j], name, r["gt_handle_visibility"][j])
                             for j in gg] for i in pp]).reshape(len(pp), len(gg), 2)
            for a, d in enumerate(DEGREE_THRESHOLDS):
                for b, s in enumerate(SHIFT_THRESHOLDS):
                    pm, _ = ref_match_pose(err, [c] * len(pp), [c] * len(gg), d, s)
                    pose_m[a][b] += [x > -1 for x in pm]
            pose_s += [r["pred_scores"][i] for i in pp]
        if n_gt:
            iou_ap[c] = [ref_ap(iou_m[t], iou_s, n_gt) for t in range(n_iou)]
        if n_gt_pose:
            pose_ap[c] = [[ref_ap(pose_m[a][b], pose_s, n_gt_pose) for b in range(n_s)] for a in range(n_d)]
    return iou_ap, pose_ap


# ------------------------------------------------------------------ data

def _pose(rng, n):
    m = np.tile(np.eye(4), (n, 1, 1))
    s = rng.uniform(0.1, 0.3, n)
    m[:, :3, :3] = s[:, None, None] * Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    m[:, :3, 3] = rng.uniform(-0.3, 0.3, (n, 3)) + [0, 0, 1.0]
    return m


def _image(classes, rng, handle=None):
    n = len(classes)
    rt = _pose(rng, n)
    sc = rng.uniform(0.4, 1.0, (n, 3))
    return {"gt_class_ids": np.array(classes), "gt_bboxes": np.zeros((n, 4), int), "gt_RTs": rt, "gt_scales": sc,
            "gt_handle_visibility": np.ones(n, int) if handle is None else np.array(handle),
            "pred_class_ids": np.array(classes), "pred_bboxes": np.zeros((n, 4), int),
            "pred_scores": rng.uniform(0.5, 1.0, n), "pred_RTs": rt.copy(), "pred_scales": sc.copy()}


def _all_classes(n_images=4, seed=0):
    rng = np.random.default_rng(seed)
    return [_image(list(range(1, 7)), rng) for _ in range(n_images)]


def _noisy(n_images, seed):
    """Random images: noisy, missing, extra and wrong-class predictions; mugs with both handle states."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_images):
        n = int(rng.integers(1, 5))
        r = _image(list(rng.integers(1, 7, n)), rng, handle=list(rng.integers(0, 2, n)))
        keep = rng.random(n) > 0.2
        rt = r["pred_RTs"][keep]
        k = len(rt)
        noise = Rotation.from_rotvec(rng.normal(0, 0.12, (k, 3))).as_matrix()
        rt[:, :3, :3] = rt[:, :3, :3] @ noise * rng.uniform(0.9, 1.1, (k, 1, 1))
        rt[:, :3, 3] += rng.normal(0, 0.02, (k, 3))
        extra = int(rng.integers(0, 3))
        cls = np.r_[r["pred_class_ids"][keep], rng.integers(1, 7, extra)]
        cls[rng.random(len(cls)) < 0.1] = rng.integers(1, 7)
        r.update(pred_class_ids=cls, pred_RTs=np.concatenate([rt, _pose(rng, extra)]),
                 pred_scales=np.concatenate([r["pred_scales"][keep] * rng.uniform(0.85, 1.15, (k, 3)),
                                             rng.uniform(0.4, 1.0, (extra, 3))]),
                 pred_scores=rng.random(len(cls)), pred_bboxes=np.zeros((len(cls), 4)))
        out.append(r)
    return out


# ------------------------------------------------------------------ geometry

def test_box_corners_and_validation() -> None:
    c = box_corners(np.array([2.0, 4.0, 6.0]))
    assert c.shape == (8, 3)
    np.testing.assert_allclose(np.abs(c), np.tile([1.0, 2.0, 3.0], (8, 1)))
    assert len({tuple(p) for p in c}) == 8
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        box_corners(np.zeros(4))
    with pytest.raises(ValueError, match=r"\(K, 4, 4\)"):
        pose_errors(np.zeros((2, 3, 3)), np.zeros((2, 3, 3)), np.zeros(2))


@pytest.mark.parametrize("formula", ["published", "corrected"])
def test_iou_matches_loop_reference(formula: str) -> None:
    rng = np.random.default_rng(1)
    gt = _pose(rng, 40)
    pred = gt.copy()
    pred[:, :3, :3] = pred[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.4, (40, 3))).as_matrix()
    pred[:, :3, 3] += rng.normal(0, 0.03, (40, 3))
    s1, s2 = rng.uniform(0.3, 1, (40, 3)), rng.uniform(0.3, 1, (40, 3))
    names = [CATEGORIES[k] for k in rng.integers(0, 6, 40)]
    handle = rng.integers(0, 2, 40)
    sym = is_symmetric(np.array([CLASS_IDS[n] for n in names]), handle)
    got = symmetric_iou_3d(pred, gt, s1, s2, sym, formula)
    want = [ref_protocol_iou(pred[k], gt[k], s1[k], s2[k], names[k], handle[k], formula) for k in range(40)]
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert (got > 0).sum() > 20


def test_published_and_corrected_iou_differ_where_they_should() -> None:
    eye = np.eye(4)[None]
    size = np.array([[0.3, 0.5, 0.2]])
    for f in ("published", "corrected"):  # identical axis-aligned boxes: both 1
        assert iou_3d(eye, eye, size, size, f)[0] == pytest.approx(1.0)
    rot = eye.copy()
    rot[0, :3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    pub = iou_3d(rot, eye, size, size, "published")[0]
    cor = iou_3d(rot, eye, size, size, "corrected")[0]
    assert abs(pub - cor) > 0.05
    assert pub == pytest.approx(ref_iou(rot[0], eye[0], size[0], size[0], "published"))
    assert cor == pytest.approx(ref_iou(rot[0], eye[0], size[0], size[0], "corrected"))
    # corrected = exact IoU of the axis-aligned bounds: for shifted axis-aligned boxes, the plain ratio
    shifted = eye.copy()
    shifted[0, 0, 3] = 0.1
    assert iou_3d(shifted, eye, size, size, "corrected")[0] == pytest.approx(0.2 / 0.4)
    with pytest.raises(ValueError, match="formula"):
        iou_3d(eye, eye, size, size, "exact")


def test_y_rotation_is_free_for_a_bottle_not_for_a_laptop() -> None:
    gt = np.eye(4)[None] * 0.2
    gt[0, 3, 3] = 1.0
    gt[0, :3, 3] = [0.0, 0.0, 1.0]
    pred = gt @ y_rotation(np.radians(36.0))[None]  # a multiple of the 18-degree search step
    size = np.array([[0.5, 1.0, 0.3]])
    for name, expect_free in [("bottle", True), ("can", True), ("bowl", True), ("laptop", False), ("camera", False)]:
        sym = is_symmetric(np.array([CLASS_IDS[name]]), np.array([1]))
        iou = symmetric_iou_3d(pred, gt, size, size, sym, "corrected")[0]
        deg, cm = pose_errors(pred, gt, sym)[0]
        assert cm == pytest.approx(0.0)
        if expect_free:
            assert iou == pytest.approx(1.0) and deg == pytest.approx(0.0, abs=1e-5)
        else:
            assert iou < 0.95 and deg == pytest.approx(36.0)
    # mug: symmetric only with the handle hidden
    mug = np.array([CLASS_IDS["mug"]])
    assert pose_errors(pred, gt, is_symmetric(mug, np.array([0])))[0, 0] == pytest.approx(0.0, abs=1e-5)
    assert pose_errors(pred, gt, is_symmetric(mug, np.array([1])))[0, 0] == pytest.approx(36.0)


def test_pose_errors_match_reference_and_ignore_scale() -> None:
    rng = np.random.default_rng(2)
    a, b = _pose(rng, 30), _pose(rng, 30)
    names = [CATEGORIES[k] for k in rng.integers(0, 6, 30)]
    handle = rng.integers(0, 2, 30)
    sym = is_symmetric(np.array([CLASS_IDS[n] for n in names]), handle)
    got = pose_errors(a, b, sym)
    want = [ref_errors(a[k], b[k], names[k], handle[k]) for k in range(30)]
    np.testing.assert_allclose(got, want, atol=1e-9)
    scaled = b.copy()
    scaled[:, :3, :3] *= 3.0
    np.testing.assert_allclose(pose_errors(scaled, b, sym)[:, 0], 0.0, atol=1e-5)


# ------------------------------------------------------------------ matching and AP

def test_iou_matching_is_strict_and_follows_the_rules() -> None:
    ious = np.array([[0.5]], dtype=np.float32)
    pm, _ = match_by_iou(ious, np.array([1]), np.array([1]), [0.49, 0.5, 0.51])
    assert pm[:, 0].tolist() == [0, -1, -1]
    # a higher-IoU GT of another class is skipped, not a stop
    pm, _ = match_by_iou(np.array([[0.9, 0.6]]), np.array([1]), np.array([2, 1]), [0.5])
    assert pm[0, 0] == 1
    # a matched GT is skipped: the second prediction takes the next GT
    pm, gm = match_by_iou(np.array([[0.9, 0.1], [0.8, 0.7]]), np.array([1, 1]), np.array([1, 1]), [0.5])
    assert pm[0].tolist() == [0, 1] and gm[0].tolist() == [0, 1]
    # the first free GT below the threshold stops the search
    pm, _ = match_by_iou(np.array([[0.4, 0.3]]), np.array([1]), np.array([2, 1]), [0.35, 0.25])
    assert pm[:, 0].tolist() == [-1, 1]


def test_iou_matching_equals_loop_reference() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        m, n = rng.integers(0, 6, 2)
        ious = rng.random((m, n)).astype(np.float32) * (rng.random((m, n)) > 0.3)
        pc, gc = rng.integers(1, 3, m), rng.integers(1, 3, n)
        pm, gm = match_by_iou(ious, pc, gc, IOU_THRESHOLDS)
        for t, thr in enumerate(IOU_THRESHOLDS):
            rp, rg = ref_match_iou(ious, pc, gc, thr)
            assert pm[t].tolist() == rp and gm[t].tolist() == rg


def test_pose_matching_is_inclusive_and_orders_by_degree_plus_cm() -> None:
    err = np.array([[[5.0, 2.0]]])
    pm, _ = match_by_pose(err, np.array([1]), np.array([1]), [4.0, 5.0], [1.5, 2.0])
    assert pm[:, :, 0].tolist() == [[-1, -1], [-1, 0]]
    err = np.array([[[1.0, 9.0], [4.0, 1.0]]])  # sums 10 and 5
    pm, _ = match_by_pose(err, np.array([1]), np.array([1, 1]), [5.0, 2.0], [10.0])
    assert pm[:, 0, 0].tolist() == [1, 0]  # (5, 10): the smaller sum; (2, 10): that fails, the next passes


def test_pose_matching_equals_loop_reference() -> None:
    rng = np.random.default_rng(4)
    grids = ([0.0, 2.0, 5.0, 10.0, 360.0], [0.0, 1.0, 5.0, 100.0]), (DEGREE_THRESHOLDS, SHIFT_THRESHOLDS)
    for it in range(60):
        d, s = grids[it % 2]
        m, n = rng.integers(0, 5, 2)
        err = np.round(rng.uniform(0, 12, (m, n, 2)) * (1, 0.5), 0)  # on thresholds and between them
        err[rng.random((m, n, 2)) < 0.1] = np.nan  # a degenerate pose passes nothing
        pc, gc = rng.integers(1, 3, m), rng.integers(1, 3, n)
        pm, gm = match_by_pose(err, pc, gc, d, s)
        for a in range(len(d)):
            for b in range(len(s)):
                rp, rg = ref_match_pose(err, pc, gc, d[a], s[b])
                assert pm[a, b].tolist() == rp and gm[a, b].tolist() == rg


def test_average_precision_equals_loop_reference() -> None:
    rng = np.random.default_rng(5)
    for _ in range(40):
        p = int(rng.integers(0, 30))
        matched = rng.random((3, p)) < rng.random((3, 1))
        scores = rng.random(p)
        n_gt = int(matched.sum(axis=1).max()) + int(rng.integers(0, 5))
        if n_gt == 0:
            continue
        got = average_precision(matched, scores, n_gt)
        want = [ref_ap(matched[k], scores, n_gt) for k in range(3)]
        np.testing.assert_allclose(got, want, atol=1e-7)
    assert average_precision(np.ones((2, 3), bool), np.ones(3), 0).tolist() == [0.0, 0.0]
    assert average_precision(np.array([True, False, True]), np.array([0.9, 0.8, 0.7]), 2) == pytest.approx(
        0.5 * 1.0 + 0.5 * (2 / 3))


# ------------------------------------------------------------------ the protocol end to end

def test_perfect_predictions_give_ap_one() -> None:
    res = _all_classes()
    out = evaluate(res)
    for f in ("published", "corrected"):
        assert out[f].summary() == dict.fromkeys(SUMMARY_KEYS, 1.0)
        for c in CATEGORIES:
            assert out[f].summary(c) == dict.fromkeys(SUMMARY_KEYS, 1.0)
    assert out["published"].n_images == 4 and out["published"].n_gt.tolist() == [4] * 6


def test_three_cm_shift_fails_2cm_passes_5cm() -> None:
    res = _all_classes()
    for r in res:
        r["pred_RTs"][:, 0, 3] += 0.03
    summary = evaluate(res)["published"].summary()
    assert summary["5deg2cm"] == 0.0 and summary["10deg2cm"] == 0.0
    assert summary["5deg5cm"] == 1.0 and summary["10deg10cm"] == 1.0
    assert summary["3D25"] == 1.0


def test_missing_predictions_lower_recall() -> None:
    res = _all_classes(n_images=4)
    for r in res[:2]:  # no predictions at all in two of four images
        for key in ("pred_class_ids", "pred_scores"):
            r[key] = r[key][:0]
        r["pred_RTs"], r["pred_scales"], r["pred_bboxes"] = np.zeros((0, 4, 4)), np.zeros((0, 3)), np.zeros((0, 4))
    out = evaluate(res)["published"]
    assert out.summary()["3D50"] == pytest.approx(0.5)
    # use_matches_for_pose: GTs missed at IoU 0.1 do not enter the pose recall (as in the reference)
    assert out.summary()["5deg5cm"] == pytest.approx(1.0)
    assert evaluate(res, use_matches_for_pose=False)["published"].summary()["5deg5cm"] == pytest.approx(0.5)


def test_false_positives_lower_precision() -> None:
    res = _all_classes(n_images=2)
    r = res[0]
    far = np.eye(4)
    far[:3, 3] = [5.0, 5.0, 5.0]
    r["pred_class_ids"] = np.r_[r["pred_class_ids"], 1]
    r["pred_scores"] = np.r_[r["pred_scores"], 2.0]  # the top-scored bottle is wrong
    r["pred_RTs"] = np.concatenate([r["pred_RTs"], far[None]])
    r["pred_scales"] = np.concatenate([r["pred_scales"], np.ones((1, 3))])
    r["pred_bboxes"] = np.zeros((7, 4))
    out = evaluate(res)["published"]
    # bottle: ranks F, T, T -> precision 1/2, 2/3 at recall 0.5, 1 -> AP = 2/3 after the right-max
    assert out.summary("bottle")["3D50"] == pytest.approx(2 / 3)
    assert out.summary("bowl")["3D50"] == 1.0


@pytest.mark.parametrize("formula", ["published", "corrected"])
def test_evaluate_equals_loop_reference(formula: str) -> None:
    res = _noisy(10, seed=11)
    got = evaluate(res, formulas=(formula,))[formula]
    iou_ap, pose_ap = ref_evaluate(res, formula)
    np.testing.assert_allclose(got.iou_ap, iou_ap, atol=1e-7)
    np.testing.assert_allclose(got.pose_ap, pose_ap, atol=1e-7)
    s = got.summary()
    assert 0 < s["3D25"] < 1 and 0 < s["10deg10cm"] < 1  # a non-trivial case


def test_curves_shapes_and_mean() -> None:
    out = evaluate(_noisy(6, seed=3))["corrected"]
    x, y = out.iou_curve()
    assert x.shape == (101,) and y.shape == (7, 101)
    np.testing.assert_allclose(y[-1], y[:6].mean(axis=0))
    x, y = out.rotation_curve()
    assert x.shape == (61,) and x[-1] == 60 and y.shape == (7, 61)
    np.testing.assert_allclose(y[:6], out.pose_ap[:, :-1, -1])
    x, y = out.translation_curve()
    assert x.shape == (21,) and x[-1] == 10 and y.shape == (7, 21)
    np.testing.assert_allclose(y[:6], out.pose_ap[:, -1, :-1])
    assert (np.diff(out.mean_iou_ap) <= 1e-12).all()  # AP cannot grow with a stricter IoU


def test_check_result_names_problems() -> None:
    r = _all_classes(1)[0]
    bad = dict(r)
    del bad["gt_RTs"]
    with pytest.raises(ValueError, match="missing key 'gt_RTs'"):
        check_result(bad)
    with pytest.raises(ValueError, match=r"'pred_scales' has shape \(6, 4\), expected \(M, 3\)"):
        check_result({**r, "pred_scales": np.zeros((6, 4))})
    with pytest.raises(ValueError, match="last row"):
        check_result({**r, "gt_RTs": r["gt_RTs"] * 2})
    assert check_result({**r, "pred_class_ids": [], "pred_scores": [], "pred_RTs": [], "pred_scales": [],
                         "pred_bboxes": []})["pred_RTs"].shape == (0, 4, 4)
    with pytest.raises(ValueError, match="results entry 0"):
        evaluate([bad])


def test_chamfer_distance() -> None:
    a = np.random.default_rng(0).random((100, 3))
    assert chamfer_distance(a, a) == 0.0
    b = np.array([[0.0, 0.0, 0.0]])
    c = np.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    assert chamfer_distance(b, c) == pytest.approx(0.1**2 + (0.1**2 + 0.2**2) / 2)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        chamfer_distance(np.zeros((0, 3)), a)
