"""A rendered tiny dataset against the on-disk format (docs/format.md).

Everything here reads the files back with the spec's reader (datagen.nocs_io) and checks the
ground truth against the pixels: NOCS against depth, ids against meta and labels, boxes against
masks, handle visibility against the handle pixels.
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from datagen import nocs_io
from datagen.library import MeshLibrary
from datagen.scene import SPD_MIN_PIXELS, spd_box_limits


def _prefixes(root):
    names = []
    for split in ("train", "val"):
        names += (root / f"{split}_list.txt").read_text().split()
    return [root / n for n in names]


def _K(root):
    i = json.loads((root / "intrinsics.json").read_text())
    return np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1.0]])


def test_layout_and_shared_files(tiny_dataset, tiny_config, library):
    root = tiny_dataset
    intr = json.loads((root / "intrinsics.json").read_text())
    c = tiny_config.camera
    assert intr == {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width, "height": c.height}
    train = (root / "train_list.txt").read_text().split()
    assert train == [f"train/{i // 10:05d}/{i % 10:04d}" for i in range(12)]
    assert (root / "val_list.txt").read_text().split() == [f"val/00000/{i:04d}" for i in range(3)]
    for prefix in _prefixes(root):
        for suffix in ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "label.pkl",
                       "gt_info.json", "nocs.npy"):
            assert (prefix.parent / f"{prefix.name}_{suffix}").is_file(), (prefix, suffix)
        assert not list(prefix.parent.glob(".*"))
    lib = MeshLibrary(library)
    for split in ("train", "val"):
        with open(root / "obj_models" / f"{split}.pkl", "rb") as fh:
            models = pickle.load(fh)
        metas = lib.instances(split)
        assert sorted(models) == sorted(m.model_id for m in metas)
        for m in metas:
            pts = lib.points(m)
            if m.category == "mug":
                pts = m.mug_s0 * (pts + np.asarray(m.mug_T0))
            assert models[m.model_id].shape == (1024, 3) and np.allclose(models[m.model_id], pts, atol=1e-6)
    with open(root / "obj_models" / "mug_meta.pkl", "rb") as fh:
        mug_meta = pickle.load(fh)
    assert sorted(mug_meta) == sorted(m.model_id for s in ("train", "val") for m in lib.instances(s, "mug"))
    manifest = json.loads((root / "manifests" / "train_shard-0000-of-0001.json").read_text())
    assert manifest["frames_owned"] == manifest["frames_rendered"] == 12
    assert len(manifest["config_hash"]) == 16 and manifest["seed"] == 0
    assert {"pyrender", "numpy", "opencv", "format"} <= set(manifest["versions"])
    assert manifest["frames_spd_invalid"] == len(manifest["spd_invalid_frames"])


def _mug_meta(root):
    with open(root / "obj_models" / "mug_meta.pkl", "rb") as fh:
        return pickle.load(fh)


def test_nocs_agrees_with_depth(tiny_dataset, capsys):
    """The label convention: back-projected depth == s R nocs' + t from _label.pkl, as stored, for every
    label pixel with depth; nocs' = s0 (nocs + T0) for mugs (SPD's mug frame), the decoded coord otherwise.

    The NOCS map comes from its own flat render pass (vertex colours = NOCS), the depth from the
    id pass's depth buffer, the pose from the layout: nothing here is fitted. Mugs are checked with
    the handle on either side of the view (the mug-frame offset T0 is along the handle axis).
    """
    K = _K(tiny_dataset)
    mug_meta = _mug_meta(tiny_dataset)
    residuals, mug_residuals = [], {"handle left": [], "handle right": []}
    for prefix in _prefixes(tiny_dataset):
        f = nocs_io.load_frame(prefix)
        P = nocs_io.back_project(f.depth_mm, K)
        lab = f.label
        for k, iid in enumerate(lab["instance_ids"]):
            m = (f.mask == iid) & (f.depth_mm > 0)
            s, R, t = float(lab["scales"][k]), lab["rotations"][k].astype(np.float64), lab["translations"][k]
            nocs = f.nocs[m].astype(np.float64)
            if lab["class_ids"][k] == 6:
                T0, s0 = mug_meta[lab["model_list"][k]]
                nocs = s0 * (nocs + T0)
            r = np.linalg.norm(P[m] - (s * nocs @ R.T + t), axis=1)
            residuals.append(r)
            if lab["class_ids"][k] == 6:
                side = "handle right" if R[0, 0] > 0 else "handle left"  # NOCS +x (the handle) in the image
                mug_residuals[side].append(r)
    r = np.concatenate(residuals) * 1000.0
    med, p99 = float(np.median(r)), float(np.percentile(r, 99))
    with capsys.disabled():
        print(f"\nNOCS vs depth over {len(r)} pixels: median {med:.3f} mm, p99 {p99:.3f} mm, "
              f"max {r.max():.3f} mm")
    # quantisation: depth 0.5 mm, NOCS 0.5 / 255 of the object's size per axis
    assert len(r) > 5000
    assert med < 1.0 and p99 < 2.5
    for side, rs in mug_residuals.items():
        assert rs, f"no mug with the {side} in the tiny dataset"
        rm = np.concatenate(rs) * 1000.0
        assert np.median(rm) < 1.0 and np.percentile(rm, 99) < 2.5, (side, np.median(rm))


def test_mug_labels_are_in_spds_mug_frame(tiny_dataset):
    """_label.pkl's mug pose = SPD's preprocessing of the plain pose kept in _gt_info.json:
    scales s / s0, translations t - s R T0, poses [(s / s0) R | t - s R T0]; other categories plain."""
    mug_meta = _mug_meta(tiny_dataset)
    mugs = 0
    for prefix in _prefixes(tiny_dataset):
        lab = nocs_io.read_label(f"{prefix}_label.pkl")
        plain = {o["inst_id"]: np.asarray(o["cam_T_obj"]) for o in nocs_io.read_gt_info(f"{prefix}_gt_info.json")
                 ["objects"] if "cam_T_obj" in o}
        for k, iid in enumerate(lab["instance_ids"]):
            T = plain[iid]
            s = np.cbrt(np.linalg.det(T[:3, :3]))
            R, t = T[:3, :3] / s, T[:3, 3]
            np.testing.assert_allclose(lab["rotations"][k], R, atol=1e-6)
            if lab["class_ids"][k] == 6:
                mugs += 1
                T0, s0 = mug_meta[lab["model_list"][k]]
                s, t = s / s0, t - s * R @ T0
            np.testing.assert_allclose(lab["scales"][k], s, rtol=1e-6)
            np.testing.assert_allclose(lab["translations"][k], t, atol=1e-6)
            np.testing.assert_allclose(lab["poses"][k][:3, :3], s * R, atol=1e-6)
            np.testing.assert_allclose(lab["poses"][k][:3, 3], t, atol=1e-6)
    assert mugs > 0


def test_ids_boxes_and_units_are_consistent(tiny_dataset):
    total_label = 0
    for prefix in _prefixes(tiny_dataset):
        f = nocs_io.load_frame(prefix)
        info = f.gt_info
        mask_ids = set(np.unique(f.mask).tolist()) - {255}
        meta = {m.inst_id: m for m in f.meta}
        assert mask_ids == set(meta), "every visible instance has a meta line and vice versa"
        valid = {i: int(((f.mask == i) & (f.depth_mm > 0)).sum()) for i in mask_ids}
        expected_label = sorted(i for i in mask_ids if meta[i].class_id > 0 and valid[i] >= SPD_MIN_PIXELS)
        lab = f.label
        assert lab["instance_ids"] == expected_label
        assert lab["class_ids"] == [meta[i].class_id for i in expected_label]
        assert lab["model_list"] == [meta[i].model_id for i in expected_label]
        assert all(1 <= c <= 6 for c in lab["class_ids"])
        n = len(expected_label)
        total_label += n
        assert lab["bboxes"].shape == (n, 4) and lab["rotations"].shape == (n, 3, 3)
        assert lab["poses"].shape == (n, 4, 4) and lab["size"].shape == (n, 3)
        max_w, max_h = spd_box_limits(f.mask.shape[1], f.mask.shape[0])
        too_big = False
        for k, iid in enumerate(expected_label):
            rows, cols = np.nonzero(f.mask == iid)
            assert lab["bboxes"][k].tolist() == [rows.min(), cols.min(), rows.max() + 1, cols.max() + 1]
            R = lab["rotations"][k].astype(np.float64)
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-5) and np.isclose(np.linalg.det(R), 1, atol=1e-5)
            s, t = float(lab["scales"][k]), lab["translations"][k]
            assert np.allclose(lab["poses"][k][:3, :3], s * R, atol=1e-6)
            assert np.allclose(lab["poses"][k][:3, 3], t) and np.allclose(lab["poses"][k][3], [0, 0, 0, 1])
            # millimetres on disk: the instance's depth lies within its size of t_z
            d = f.depth_mm[(f.mask == iid) & (f.depth_mm > 0)].astype(np.float64)
            assert abs(np.median(d) - 1000 * t[2]) < 1000 * s * 0.6
            y1, x1, y2, x2 = lab["bboxes"][k]
            too_big |= (x2 - x1 > max_w) or (y2 - y1 > max_h)
        assert lab["spd_valid"] == info["spd_valid"] == (not too_big and n > 0)
        # gt_info: BOP's counts
        objs = {o["inst_id"]: o for o in info["objects"]}
        for iid, o in objs.items():
            assert o["px_count_visib"] == int((f.mask == iid).sum())
            assert o["px_count_valid"] == valid.get(iid, 0)
            assert o["px_count_valid"] <= o["px_count_visib"] <= o["px_count_all"]
            assert 0.0 <= o["visib_fract"] <= 1.0
            assert o["in_label"] == (iid in expected_label)
            if o["px_count_visib"]:
                x, y, w, h = o["bbox_visib"]
                bx, by, bw, bh = o["bbox_obj"]
                assert bx <= x and by <= y and bx + bw >= x + w and by + bh >= y + h
    assert total_label >= 20


def test_labels_match_the_library(tiny_dataset, library):
    lib = MeshLibrary(library)
    metas = {m.model_id: m for s in ("train", "val") for m in lib.instances(s)}
    for prefix in _prefixes(tiny_dataset):
        lab = nocs_io.read_label(f"{prefix}_label.pkl")
        for k, mid in enumerate(lab["model_list"]):
            meta = metas[mid]
            s0 = meta.mug_s0 if meta.category == "mug" else 1.0  # mugs: SPD's mug frame
            assert np.isclose(lab["scales"][k], meta.scale / s0, rtol=1e-6)
            if meta.category == "mug":  # 2 max |p| of the mug-frame points: what SPD pairs with the mug pose
                pts = meta.mug_s0 * (lib.points(meta).astype(np.float64) + np.asarray(meta.mug_T0))
                assert np.allclose(lab["size"][k], 2 * np.abs(pts).max(0), atol=1e-5)
                assert not np.allclose(lab["size"][k], meta.extent, atol=1e-3)
            else:
                assert np.allclose(lab["size"][k], meta.extent, atol=1e-5), "2 max |p| of the centred model"


def test_handle_visibility_follows_the_handle_pixels(tiny_dataset, tiny_config):
    mugs = 0
    for prefix in _prefixes(tiny_dataset):
        lab = nocs_io.read_label(f"{prefix}_label.pkl")
        info = {o["inst_id"]: o for o in nocs_io.read_gt_info(f"{prefix}_gt_info.json")["objects"]}
        for k, iid in enumerate(lab["instance_ids"]):
            if lab["class_ids"][k] == 6:
                mugs += 1
                hp = info[iid]["handle_px"]
                assert lab["handle_visibility"][k] == int(hp >= tiny_config.output.handle_min_pixels)
                assert hp <= info[iid]["px_count_visib"]
            else:
                assert lab["handle_visibility"][k] == 1
    assert mugs > 0


def test_float_nocs_agrees_with_the_coord_map(tiny_dataset):
    for prefix in _prefixes(tiny_dataset)[:5]:
        f = nocs_io.load_frame(prefix)
        nf = np.load(f"{prefix}_nocs.npy")
        assert nf.shape == (*f.mask.shape, 3) and nf.dtype == np.float32
        inst = np.isin(f.mask, [m.inst_id for m in f.meta if m.class_id > 0])
        assert np.all(np.isnan(nf[~inst]))
        # derived from depth and pose, compared with the independent 8-bit NOCS pass
        assert np.abs(nf[inst] - f.nocs[inst]).max() < 1.5 / 255
        assert np.all(np.abs(nf[inst]) <= 0.5 + 1.0 / 255)


@pytest.mark.parametrize("split", ["train", "val"])
def test_frames_use_their_split_instances(tiny_dataset, split):
    for prefix in _prefixes(tiny_dataset):
        if prefix.parent.parent.name != split:
            continue
        for m in nocs_io.read_meta(f"{prefix}_meta.txt"):
            if m.class_id > 0:
                assert f"_{split}_" in m.model_id
            else:
                assert m.model_id.startswith("distractor_") and m.synset == "00000000"
