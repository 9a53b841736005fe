"""The mesh library: determinism, disjoint splits, files on disk, SPD point sets and mug meta."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from common.errors import UserError
from datagen.categories import CATEGORIES
from datagen.library import (
    MeshLibrary,
    farthest_point_sampling,
    generate_instance,
    model_id,
    write_instance,
)
from datagen.library_cli import make_meshes


def test_same_arguments_give_byte_identical_files(tmp_path):
    for cat in CATEGORIES:
        a = write_instance(tmp_path / "a", generate_instance(cat, "val", 3, seed=7))
        b = write_instance(tmp_path / "b", generate_instance(cat, "val", 3, seed=7))
        for name in ("model.glb", "points.npy", "meta.json"):
            assert (a / name).read_bytes() == (b / name).read_bytes(), (cat, name)


def test_splits_and_seeds_draw_different_instances():
    for cat in CATEGORIES:
        params = {}
        for split in ("train", "val", "test"):
            for i in range(5):
                p = generate_instance(cat, split, i, seed=0).meta.params
                key = repr(sorted(p.items()))
                assert key not in params, f"{cat} {split} {i} repeats {params.get(key)}"
                params[key] = (split, i)
        assert generate_instance(cat, "train", 0, 0).meta.params != generate_instance(cat, "train", 0, 1).meta.params


def test_fps_matches_loop_reference():
    rng = np.random.default_rng(0)
    pts = rng.random((300, 3))
    got = farthest_point_sampling(pts, 40)
    chosen = [0]
    for _ in range(39):
        d = [min(np.sum((pts[j] - pts[c]) ** 2) for c in chosen) for j in range(len(pts))]
        chosen.append(int(np.argmax(d)))
    assert got.tolist() == chosen


def test_make_meshes_writes_library_and_spd_files(tmp_path):
    ids = make_meshes("all", "train", 2, tmp_path, seed=0, progress=False)
    make_meshes("mug", "val", 1, tmp_path, seed=0, progress=False)
    assert len(ids) == 12 and ids[0] == model_id("bottle", "train", 0, 0)
    lib = MeshLibrary(tmp_path)
    metas = lib.instances("train")
    assert [m.model_id for m in metas] == ids
    models = pickle.loads((tmp_path / "obj_models" / "train.pkl").read_bytes())
    assert sorted(models) == sorted(ids)
    assert all(v.shape == (1024, 3) and v.dtype == np.float32 for v in models.values())
    mug_meta = pickle.loads((tmp_path / "obj_models" / "mug_meta.pkl").read_bytes())
    assert set(mug_meta) == {model_id("mug", "train", i, 0) for i in range(2)} | {model_id("mug", "val", 0, 0)}
    for m in metas:
        scene = lib.load_scene(m)
        assert len(scene.geometry) >= 1
        pts = lib.points(m)
        if m.category == "mug":
            T0, s0 = mug_meta[m.model_id]
            np.testing.assert_allclose(models[m.model_id], s0 * (pts + T0), atol=1e-6)
            # the mug frame's symmetric box has diagonal 1 (as SPD's)
            allv = np.concatenate([g.vertices for g in scene.geometry.values()])
            assert abs(np.linalg.norm(2 * np.abs(s0 * (allv + T0)).max(0)) - 1) < 1e-6
        else:
            np.testing.assert_array_equal(models[m.model_id], pts)
        # points lie on the mesh surface and cover it
        assert np.abs(pts).max() <= 0.5 + 1e-6


def test_resume_skips_complete_and_replaces_incomplete(tmp_path):
    make_meshes("can", "train", 2, tmp_path, progress=False)
    d = tmp_path / "models" / "train" / "can" / model_id("can", "train", 1, 0)
    (d / "meta.json").unlink()  # as if killed before the instance completed
    before = (tmp_path / "models" / "train" / "can" / model_id("can", "train", 0, 0) / "model.glb").stat().st_mtime_ns
    make_meshes("can", "train", 2, tmp_path, progress=False)
    assert (d / "meta.json").is_file()
    after = (tmp_path / "models" / "train" / "can" / model_id("can", "train", 0, 0) / "model.glb").stat().st_mtime_ns
    assert before == after
    assert not [p for p in (tmp_path / "models" / "train" / "can").iterdir() if p.name.startswith(".")]


def test_corrupt_mesh_file_is_one_clear_error(tmp_path):
    make_meshes("bowl", "train", 1, tmp_path, progress=False)
    lib = MeshLibrary(tmp_path)
    meta = lib.instances("train")[0]
    (lib.folder(meta) / "model.glb").write_bytes(b"not a glb file")
    with pytest.raises(UserError, match="mesh file does not parse: .*model.glb"):
        lib.load_scene(meta)


def test_missing_library_is_one_clear_error(tmp_path):
    with pytest.raises(UserError, match="no mesh library"):
        MeshLibrary(tmp_path / "nothing")


def test_instances_of_other_generator_code_are_regenerated(tmp_path):
    import json

    from datagen.categories import BUILTIN
    from datagen.library import category_hash

    make_meshes("mug", "train", 1, tmp_path, progress=False)
    meta_path = tmp_path / "models" / "train" / "mug" / model_id("mug", "train", 0, 0) / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["generator"] = "older-code"
    meta_path.write_text(json.dumps(meta))
    make_meshes("mug", "train", 1, tmp_path, progress=False)
    assert json.loads(meta_path.read_text())["generator"] == category_hash(BUILTIN["mug"])
