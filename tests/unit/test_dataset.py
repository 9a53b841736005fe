"""The SPD sample builder against a hand-made frame, and its small pure pieces against the formulas."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import UserError
from datagen.categories import CATEGORIES
from pipelines.data.frames import Frame, FrameSource, check_label
from pipelines.data.samples import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    build_sample,
    remap_choose,
    sample_choose,
    square_crop,
    symmetric_canonical,
)

K = (577.5, 577.5, 319.5, 239.5)


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def hand_made_frame(cat: str, inst_id: int = 3, box=(100, 200, 180, 300)):
    """A 480 x 640 frame with one rectangular instance at constant depth 800 mm."""
    H, W = 480, 640
    y1, x1, y2, x2 = box
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.zeros((H, W), np.uint16)
    mask = np.full((H, W), 255, np.uint8)
    mask[y1:y2, x1:x2] = inst_id
    depth[y1:y2, x1:x2] = 800
    depth[y1 + 5, x1 + 5] = 0  # a missing reading inside the mask
    coord = np.zeros((H, W, 3), np.float32)
    vv, uu = np.mgrid[0:H, 0:W]
    coord[..., 0] = (uu / W - 0.5) * 0.8
    coord[..., 1] = (vv / H - 0.5) * 0.8
    coord[..., 2] = 0.1
    R = _rot(1, 0.7) @ _rot(0, 0.3)
    label = {"instance_ids": [inst_id], "class_ids": [CATEGORIES.index(cat) + 1], "bboxes": np.array([box]),
             "scales": np.array([0.2]), "rotations": np.array([R]), "translations": np.array([[0.1, -0.05, 0.8]]),
             "model_list": ["m0"]}
    source = FrameSource("test", None, ("x",), {"m0": rng.random((1024, 3)).astype(np.float32) - 0.5},
                         {"m0": [np.array([0.1, 0.0, 0.0]), 0.9]}, K)
    return Frame(rgb, depth, mask, coord, label), source


def test_square_crop_rule():
    assert square_crop(np.array([100, 200, 180, 300]), 480, 640) == (80, 200, 190, 310)  # side (100 // 40 + 1) * 40
    assert square_crop(np.array([0, 0, 30, 30]), 480, 640) == (0, 40, 0, 40)  # shifted inside
    assert square_crop(np.array([400, 600, 480, 640]), 480, 640) == (360, 480, 520, 640)  # shifted inside
    assert square_crop(np.array([0, 0, 480, 640]), 480, 640) == (20, 460, 100, 540)  # at most 440


def test_choose_subset_and_wrap_padding():
    valid = np.zeros(100, bool)
    valid[[3, 7, 9]] = True
    np.testing.assert_array_equal(sample_choose(valid, 7, None), [3, 7, 9, 3, 7, 9, 3])
    valid[:] = True
    got = sample_choose(valid, 10, np.random.default_rng(0))
    assert len(np.unique(got)) == 10 and np.all(np.diff(got) > 0)


def test_deterministic_choose_covers_the_whole_instance():
    """Evaluation (rng None) must not take the first rows of a large mask: the subset spans all of it."""
    valid = np.zeros((40, 40), bool)
    valid[5:35, 8:30] = True  # 660 pixels for 64 points
    got = sample_choose(valid.ravel(), 64, None)
    rows = got // 40
    assert len(np.unique(got)) == 64 and np.all(valid.ravel()[got])
    assert rows.min() <= 6 and rows.max() >= 33  # top to bottom
    np.testing.assert_array_equal(got, sample_choose(valid.ravel(), 64, None))  # deterministic


def test_remap_choose_matches_formula():
    choose = np.array([0, 41, 120 * 120 - 1, 5 * 120 + 77])
    got = remap_choose(choose, 120, 64)
    want = [int(np.floor((c // 120) * 64 / 120) * 64 + np.floor((c % 120) * 64 / 120)) for c in choose]
    assert got.tolist() == want


def test_symmetric_canonical_removes_the_y_rotation():
    R = _rot(1, 1.1) @ _rot(0, 0.4)
    S = symmetric_canonical(R)
    Rc = R @ S
    assert abs(Rc[0, 2] - Rc[2, 0]) < 1e-12 and Rc[0, 0] + Rc[2, 2] > 0
    np.testing.assert_allclose(S @ S.T, np.eye(3), atol=1e-12)
    # the canonical rotation is the same whatever the object's rotation about its own y axis
    R0 = _rot(0, 0.4) @ _rot(2, 0.2)
    canon = [R0 @ _rot(1, a) @ symmetric_canonical(R0 @ _rot(1, a)) for a in (0.0, 1.1, 2.5, -2.0)]
    for Rc in canon[1:]:
        np.testing.assert_allclose(Rc, canon[0], atol=1e-9)


def test_sample_matches_hand_computation():
    frame, source = hand_made_frame("laptop")
    priors = np.random.default_rng(1).random((6, 1024, 3)).astype(np.float32)
    smp = build_sample(frame, 0, source, priors, 64, 256, None, False)
    rmin, cmin, side = 80, 190, 120
    raw = smp["raw_choose"]
    rows, cols = raw // side + rmin, raw % side + cmin
    assert np.all(frame.mask[rows, cols] == 3) and np.all(frame.depth[rows, cols] > 0)
    assert len(np.unique(raw)) == 256  # more valid pixels than points: a subset, no padding
    z = 0.8
    np.testing.assert_allclose(smp["points"][:, 2], z)
    np.testing.assert_allclose(smp["points"][:, 0], (cols - K[2]) * z / K[0], rtol=1e-6)
    np.testing.assert_allclose(smp["points"][:, 1], (rows - K[3]) * z / K[1], rtol=1e-6)
    np.testing.assert_allclose(smp["nocs"], frame.coord[rows, cols])
    np.testing.assert_array_equal(smp["choose"], remap_choose(raw, side, 64))
    assert smp["rgb"].shape == (3, 64, 64)
    crop_mean = frame.rgb[rmin : rmin + side, cmin : cmin + side].reshape(-1, 3).mean(0) / 255.0
    np.testing.assert_allclose(smp["rgb"].reshape(3, -1).mean(1), (crop_mean - IMAGENET_MEAN) / IMAGENET_STD,
                               atol=0.05)
    np.testing.assert_allclose(smp["sRT"][:3, :3], 0.2 * frame.label["rotations"][0], atol=1e-6)
    np.testing.assert_array_equal(smp["prior"], priors[CATEGORIES.index("laptop")])


def test_mug_frame_and_symmetric_rotation_keep_the_pose_consistent():
    """Labels are read as stored (mugs: SPD's mug frame); only a mug's NOCS moves, s0 (nocs + T0)."""
    for cat in ("mug", "bottle"):
        frame, source = hand_made_frame(cat)
        lab = frame.label
        smp = build_sample(frame, 0, source, np.zeros((6, 1024, 3), np.float32), 64, 128, None, False)
        # the same camera point must follow from the stored label and from the sample
        s, R, t = lab["scales"][0], lab["rotations"][0], lab["translations"][0]
        raw_nocs = frame.coord[smp["raw_choose"] // 120 + 80, smp["raw_choose"] % 120 + 190].astype(np.float64)
        if cat == "mug":
            T0, s0 = source.mug_meta["m0"]
            raw_nocs = s0 * (raw_nocs + T0)
            np.testing.assert_allclose(smp["nocs"], raw_nocs, atol=1e-6)
            np.testing.assert_allclose(smp["sRT"][:3, :3], s * R, atol=1e-6)  # the label as stored
            np.testing.assert_allclose(smp["sRT"][:3, 3], t, atol=1e-6)
        p_raw = s * raw_nocs @ R.T + t
        p_smp = smp["nocs"] @ smp["sRT"][:3, :3].T + smp["sRT"][:3, 3]
        np.testing.assert_allclose(p_smp, p_raw, atol=1e-5)
    assert smp["rotation"][0, 2] == pytest.approx(smp["rotation"][2, 0], abs=1e-6)  # bottle: canonical


def test_a_hidden_handle_makes_a_mug_symmetric_only_when_asked():
    """hidden_mugs_symmetric: a mug with handle_visibility 0 gets the canonical rotation about y, and its NOCS
    the same rotation, so the camera points still follow from the sample's pose; a visible handle keeps the label."""
    priors = np.zeros((6, 1024, 3), np.float32)
    for visible, asked, canonical in ((0, True, True), (0, False, False), (1, True, False), (None, True, False)):
        frame, source = hand_made_frame("mug")
        if visible is not None:
            frame.label["handle_visibility"] = np.array([visible], np.int32)
        smp = build_sample(frame, 0, source, priors, 64, 128, None, False, hidden_mugs_symmetric=asked)
        R = frame.label["rotations"][0]
        got = smp["rotation"].astype(np.float64)
        if canonical:
            assert got[0, 2] == pytest.approx(got[2, 0], abs=1e-6) and got[0, 0] + got[2, 2] > 0
            np.testing.assert_allclose(got[:, 1], R[:, 1], atol=1e-6)  # a rotation about the mug's own y axis
        else:
            np.testing.assert_allclose(got, R, atol=1e-6)
        plain = build_sample(frame, 0, source, priors, 64, 128, None, False)
        p_plain = plain["nocs"] @ plain["sRT"][:3, :3].T + plain["sRT"][:3, 3]
        p_smp = smp["nocs"] @ smp["sRT"][:3, :3].T + smp["sRT"][:3, 3]
        np.testing.assert_allclose(p_smp, p_plain, atol=1e-5)


def test_augmentation_is_seeded_and_bounded():
    frame, source = hand_made_frame("can")
    priors = np.zeros((6, 1024, 3), np.float32)
    a = build_sample(frame, 0, source, priors, 64, 128, np.random.default_rng(5), True)
    b = build_sample(frame, 0, source, priors, 64, 128, np.random.default_rng(5), True)
    c = build_sample(frame, 0, source, priors, 64, 128, None, False)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert np.abs(a["translation"] - c["translation"]).max() <= 0.01 + 1e-6  # global shift
    assert not np.array_equal(a["rgb"], c["rgb"])  # colour jitter


def test_too_few_pixels_gives_none():
    frame, source = hand_made_frame("bowl", box=(100, 200, 107, 208))  # 56 pixels, one without depth
    assert build_sample(frame, 0, source, np.zeros((6, 1024, 3), np.float32), 64, 128, None, False) is None


def test_fit_priors_keeps_or_subsamples_points():
    from common.errors import UserError
    from pipelines.data.prepare import fit_priors

    priors = np.random.default_rng(3).random((6, 1024, 3)).astype(np.float32)
    assert fit_priors(priors, 1024) is priors
    sub = fit_priors(priors, 256)
    assert sub.shape == (6, 256, 3)
    for c in range(6):  # every kept point is one of the originals, none twice
        kept = {tuple(p) for p in sub[c]}
        assert len(kept) == 256 and kept <= {tuple(p) for p in priors[c]}
    with pytest.raises(UserError, match="nv_prior is 2048"):
        fit_priors(priors, 2048)


def test_a_label_with_a_class_id_out_of_range_or_missing_is_named():
    label = hand_made_frame("mug")[0].label
    check_label(label, "f_label.pkl")
    for bad in ([7], [0], [6, 6]):
        with pytest.raises(UserError, match="f_label.pkl: expected one class id in 1..6 per instance"):
            check_label(dict(label, class_ids=bad), "f_label.pkl")
    with pytest.raises(UserError, match="has no key 'scales'"):
        check_label({k: v for k, v in label.items() if k != "scales"}, "f_label.pkl")
    check_label(dict(label, handle_visibility=np.array([0])), "f_label.pkl")
    with pytest.raises(UserError, match="f_label.pkl: expected one handle_visibility per instance"):
        check_label(dict(label, handle_visibility=np.array([1, 0])), "f_label.pkl")
