"""A ShapeNetCore source end to end: a fake ShapeNetCore tree (tests/mesh_quirks.py: mugs and laptops, half in
v1's layout and axes, half in v2's) serves the laptop and the mug beside four procedural NOCS categories; the
six are NOCS's six by their facts, the tiny train-eval runs on them, and ShapeNet's axes land in NOCS's."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from datagen import nocs_io
from pipelines.config import load_pipeline_config
from tests.helpers import write_config
from tests.mesh_quirks import write_fake_shapenet


def test_a_shapenet_tree_of_both_layouts_serves_the_tiny_train_eval(tmp_path):
    from datagen.library import MeshLibrary

    root = tmp_path / "ShapeNetCore"
    tree = write_fake_shapenet(root)
    mugs, laptops = sorted(tree["03797390"]), sorted(tree["03642806"])
    cats = ["bottle", "bowl", "camera", "can",
            {"name": "laptop", "shapenet": str(root), "train": laptops[:2], "val": laptops[2:]},
            {"name": "mug", "shapenet": str(root), "train": mugs[:2], "val": mugs[2:]}]
    path = write_config(tmp_path, data={"categories": cats})
    cfg = load_pipeline_config(path)
    assert cfg.categories.is_nocs and not cfg.categories.is_builtin_nocs
    assert [c.source for c in cfg.categories][4:] == ["ShapeNetCore", "ShapeNetCore"]
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "run", "train-eval", "--config", str(path),
                           "--out", str(run)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert list(metrics["per_class"]) == ["bottle", "bowl", "camera", "can", "laptop", "mug"]
    # each split holds one v1 and one v2 model of each; in NOCS axes both ways
    lib = MeshLibrary(cfg.data.meshes)
    for split, ids in (("train", (mugs[:2], laptops[:2])), ("val", (mugs[2:], laptops[2:]))):
        for meta, mid in zip(lib.instances(split, "laptop", cfg.categories), ids[1]):
            assert meta.source == "ShapeNetCore" and meta.params["source"].endswith(".obj")
            pts = lib.points(meta)
            ext = np.ptp(pts, axis=0)
            high = pts[pts[:, 1] > 0.5 * pts[:, 1].max()]  # the screen stands at the back, -z
            assert ext[0] == ext.max() and high[:, 2].mean() < -0.1, (mid, tree["03642806"][mid], ext)
        for meta in lib.instances(split, "mug", cfg.categories):
            scene = lib.load_scene(meta)
            handle = np.concatenate([g.vertices for n, g in scene.geometry.items() if n.startswith("handle")])
            axis = -meta.mug_T0[0]  # SPD's mug frame: the body's axis, the handle on +x of it
            assert axis < 0 and handle[:, 0].min() > axis and handle[:, 0].mean() > 0.2, (meta.params, axis)
    # CAMERA's _meta.txt lines: ShapeNet's synsets; no categories.json, as NOCS's six write none
    root_frames = cfg.dataset_root
    assert not (root_frames / "categories.json").exists()
    seen = set()
    prefixes = [p for s in ("train", "val") for p in (root_frames / f"{s}_list.txt").read_text().split()]
    for prefix in prefixes:
        for line in nocs_io.read_meta(str(root_frames / prefix) + "_meta.txt"):
            if line.class_id in (5, 6):
                seen.add(line.class_id)
                assert line.synset == ("03642806" if line.class_id == 5 else "03797390")
    assert 6 in seen  # the mugs; the big laptops may draw no place in the tiny config's few layouts
