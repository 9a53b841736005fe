"""`datagen export` of the tiny rendered dataset: BOP's layout held to the frames it came from (the model placed by
scene_gt is the library's instance in its frame's pose and covers its masks, bbox_obj is its projection's box,
the pixel counts are the masks', depth x depth_scale is the frame's depth, the diameters are the models' own), COCO
annotations read back by pycocotools as the instance masks, bad input one line each, and the dataset unchanged."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from common.errors import UserError
from datagen import nocs_io


def _digest(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def bop(tiny_dataset, tmp_path_factory):
    from datagen.export import export_dataset

    before = _digest(tiny_dataset)
    out = export_dataset("bop", tiny_dataset, tmp_path_factory.mktemp("export") / "bop", progress=False)
    assert _digest(tiny_dataset) == before  # nothing in the source dataset changes
    return out


def _read_png(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def test_bop_layout_files_and_models(bop, tiny_dataset):
    cam = json.loads((bop / "camera.json").read_text())
    intr = json.loads((tiny_dataset / "intrinsics.json").read_text())
    assert cam == {"cx": intr["cx"], "cy": intr["cy"], "depth_scale": 1.0, "fx": intr["fx"], "fy": intr["fy"],
                   "height": intr["height"], "width": intr["width"]}
    info = json.loads((bop / "models" / "models_info.json").read_text())
    cats = json.loads((bop / "obj_categories.json").read_text())
    assert sorted(info) == sorted(cats) and len(info) >= 12
    for obj_id, mi in info.items():
        v = trimesh.load(bop / "models" / f"obj_{int(obj_id):06d}.ply", process=False).vertices
        d = np.sqrt(((v[:, None] - v[None]) ** 2).sum(-1)).max() if len(v) <= 4000 else None
        if d is not None:  # the diameter is the model's own largest vertex distance
            assert np.isclose(mi["diameter"], d, rtol=1e-9)
        lo, hi = v.min(0), v.max(0)
        assert np.allclose([mi["min_x"], mi["min_y"], mi["min_z"]], lo) and np.allclose(
            [mi["size_x"], mi["size_y"], mi["size_z"]], hi - lo)
        c = cats[obj_id]
        assert c["class_id"] == ["bottle", "bowl", "camera", "can", "laptop", "mug"].index(c["category"]) + 1
        assert ("symmetries_continuous" in mi) == (c["category"] in ("bottle", "bowl", "can"))
    targets = json.loads((bop / "test_targets_bop19.json").read_text())
    val_gt = {int(p.parent.name): json.loads(p.read_text()) for p in (bop / "val").glob("*/scene_gt.json")}
    assert sum(t["inst_count"] for t in targets) == sum(len(g) for s in val_gt.values() for g in s.values()) > 0


def test_bop_scenes_against_the_frames_they_came_from(bop, tiny_dataset, library):
    from datagen.library import MeshLibrary

    lib = MeshLibrary(library)
    metas = {m.model_id: m for s in ("train", "val") for m in lib.instances(s)}
    cats = json.loads((bop / "obj_categories.json").read_text())
    n_objects = 0
    for split in ("train", "val"):
        for prefix in (tiny_dataset / f"{split}_list.txt").read_text().split():
            folder, frame = prefix.split("/")[-2:]
            d = bop / split / f"{int(folder):06d}"
            im = str(int(frame))
            src = tiny_dataset / prefix
            cam = json.loads((d / "scene_camera.json").read_text())[im]
            Km = np.array(cam["cam_K"]).reshape(3, 3)
            depth = _read_png(d / "depth" / f"{int(frame):06d}.png")
            assert np.array_equal(depth * cam["depth_scale"], nocs_io.read_depth(f"{src}_depth.png"))
            assert (d / "rgb" / f"{int(frame):06d}.png").read_bytes() == Path(f"{src}_color.png").read_bytes()
            gts = json.loads((d / "scene_gt.json").read_text())[im]
            infos = json.loads((d / "scene_gt_info.json").read_text())[im]
            shown = [o for o in nocs_io.read_gt_info(f"{src}_gt_info.json")["objects"]
                     if o["class_id"] > 0 and "cam_T_obj" in o]
            assert len(gts) == len(infos) == len(shown)
            for k, (gt, info, o) in enumerate(zip(gts, infos, shown)):
                n_objects += 1
                assert cats[str(gt["obj_id"])]["model_id"] == o["model_id"]
                R, t = np.array(gt["cam_R_m2c"]).reshape(3, 3), np.array(gt["cam_t_m2c"])
                v = trimesh.load(bop / "models" / f"obj_{gt['obj_id']:06d}.ply", process=False).vertices
                placed = v @ R.T + t  # mm
                # the library's instance in the frame's plain pose (p_cam = s R p_nocs + t): the same points
                scene = lib.load_scene(metas[o["model_id"]])
                nocs = np.concatenate([g.vertices for g in scene.dump() if len(g.faces)])
                T = np.array(o["cam_T_obj"])
                assert np.allclose(placed, (nocs @ T[:3, :3].T + T[:3, 3]) * 1000.0, atol=0.05)
                uv = placed[:, :2] / placed[:, 2:] * [Km[0, 0], Km[1, 1]] + [Km[0, 2], Km[1, 2]]
                amodal = _read_png(d / "mask" / f"{int(frame):06d}_{k:06d}.png") > 0
                visib = _read_png(d / "mask_visib" / f"{int(frame):06d}_{k:06d}.png") > 0
                assert np.array_equal(visib, nocs_io.read_mask(f"{src}_mask.png") == o["inst_id"])
                assert not (visib & ~amodal).any()
                # the projection covers the silhouette and falls inside it (1 px of rasterisation)
                pts = trimesh.load(bop / "models" / f"obj_{gt['obj_id']:06d}.ply").sample(20000, seed=0) @ R.T + t
                pix = np.round(pts[:, :2] / pts[:, 2:] * [Km[0, 0], Km[1, 1]] + [Km[0, 2], Km[1, 2]]).astype(int)
                h, w = amodal.shape
                inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
                grown = cv2.dilate(amodal.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                if inside.sum() > 50:
                    assert grown[pix[inside, 1], pix[inside, 0]].mean() > 0.97  # sub-pixel slivers rasterise to nothing
                # bbox_obj: the box of the projection, the part outside the frame included
                x0, y0 = np.floor(uv.min(0) + 0.5).astype(int)
                x1, y1 = np.floor(uv.max(0) + 0.5).astype(int)
                assert np.allclose(info["bbox_obj"], [x0, y0, x1 - x0 + 1, y1 - y0 + 1], atol=2), (info, uv.min(0))
                assert info["px_count_visib"] == visib.sum() and info["px_count_valid"] == (amodal & (depth > 0)).sum()
                inframe = x0 >= 0 and y0 >= 0 and x1 < w and y1 < h
                assert info["px_count_all"] >= amodal.sum() and (info["px_count_all"] == amodal.sum()) == inframe \
                    or not inframe
                assert np.isclose(info["visib_fract"], info["px_count_visib"] / info["px_count_all"])
    assert n_objects > 30


def test_coco_annotations_read_back_as_the_instance_masks(tiny_dataset, tmp_path):
    from pycocotools.coco import COCO

    from datagen.export import export_dataset

    out = export_dataset("coco", tiny_dataset, tmp_path / "coco", progress=False)
    for split in ("train", "val"):
        coco = COCO(str(out / f"{split}.json"))
        assert [c["name"] for c in coco.loadCats(coco.getCatIds())] == ["bottle", "bowl", "camera", "can", "laptop",
                                                                         "mug"]
        prefixes = (tiny_dataset / f"{split}_list.txt").read_text().split()
        assert len(coco.getImgIds()) == len(prefixes)
        n = 0
        for img in coco.loadImgs(coco.getImgIds()):
            assert (tiny_dataset / img["file_name"]).is_file()
            prefix = tiny_dataset / img["file_name"][: -len("_color.png")]
            inst = nocs_io.read_mask(f"{prefix}_mask.png")
            lines = {m.inst_id: m for m in nocs_io.read_meta(f"{prefix}_meta.txt") if m.class_id > 0}
            anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
            assert len(anns) == sum((inst == i).any() for i in lines)
            for a in anns:
                m = coco.annToMask(a).astype(bool)
                (iid,) = [i for i in lines if np.array_equal(inst == i, m)]
                assert a["category_id"] == lines[iid].class_id and a["area"] == m.sum() and a["iscrowd"] == 0
                ys, xs = np.nonzero(m)
                assert np.allclose(a["bbox"], [xs.min(), ys.min(), np.ptp(xs) + 1, np.ptp(ys) + 1])
                n += 1
        assert n >= 8


def test_bad_export_input_is_one_line_each(tiny_dataset, tmp_path):
    from datagen.export import export_dataset

    with pytest.raises(UserError, match=r"is not a dataset of datagen render"):
        export_dataset("coco", tmp_path, tmp_path / "out")
    with pytest.raises(UserError, match=r"unknown export format 'yolo' \(expected one of: bop, coco\)"):
        export_dataset("yolo", tiny_dataset, tmp_path / "out")
    with pytest.raises(UserError, match=r"dataset .* has no split 'test'"):
        export_dataset("coco", tiny_dataset, tmp_path / "out", splits=("test",))
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    with pytest.raises(UserError, match=r"--out .*full exists and is not empty; give a new folder or --overwrite"):
        export_dataset("coco", tiny_dataset, full)
    assert (full / "keep.txt").read_text() == "mine"
    export_dataset("coco", tiny_dataset, full, overwrite=True, progress=False)
    assert sorted(p.name for p in full.iterdir()) == ["train.json", "val.json"]
    for args in (["--format", "yolo", "--dataset", str(tiny_dataset), "--out", str(tmp_path / "o")],
                 ["--format", "bop", "--dataset", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]):
        proc = subprocess.run([sys.executable, "-m", "datagen.cli", "export", *args], capture_output=True, text=True)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith("error:")


@pytest.mark.parametrize("fmt", ["both", "bop"])
def test_datagen_render_writes_bop_directly_as_the_export_writes_it(fmt, tiny_config, tiny_dataset, bop, tmp_path):
    """data.output.format both / bop: the BOP layout in <out>/bop while rendering, file for file what `datagen
    export` makes of the NOCS frames; bop alone writes no NOCS frame; a second run renders nothing again."""
    import dataclasses

    from datagen.shard_writer import render_shard

    cfg = dataclasses.replace(tiny_config, output=dataclasses.replace(tiny_config.output, format=fmt))
    out = tmp_path / "frames"
    render_shard(cfg, shard=0, num_shards=1, out=out)
    mine = {k: v for k, v in _digest(out / "bop").items() if "/.frames/" not in k}
    assert mine == _digest(bop)
    nocs_frames = list(out.glob("*/0000*/*_label.pkl"))
    assert (len(nocs_frames) == 0) == (fmt == "bop")
    again = render_shard(cfg, shard=0, num_shards=1, out=out)
    assert all(m["frames_rendered"] == 0 for m in again)
    assert {k: v for k, v in _digest(out / "bop").items() if "/.frames/" not in k} == mine
