"""The category registry: sets, the teapot, a user's mesh folder, bad input, N-fold symmetry in training
targets and in the metrics against loop references."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from common.configtools import to_dict
from common.errors import UserError
from datagen.categories import BUILTIN, NOCS, NOCS_NAMES, CategoryEntry, CategorySet, Symmetry, resolve_categories
from datagen.dataset_config import dataset_config_from_dict
from tests.category_meshes import write_crate_folder

DATA = {"meshes": "m", "splits": {"train": {"frames": 1}}}


def test_the_default_set_is_nocs_and_leaves_the_written_config_as_it_was():
    cfg = dataset_config_from_dict(DATA)
    assert cfg.category_set is NOCS and NOCS.names == NOCS_NAMES
    assert "categories" not in to_dict(cfg)  # so every NOCS dataset keeps its config hash
    assert [NOCS.class_id(n) for n in NOCS_NAMES] == [1, 2, 3, 4, 5, 6]
    assert NOCS.continuous_ids() == (0, 1, 3) and NOCS.hidden_symmetric_ids() == (5,)
    assert [c.synset_id for c in NOCS] == ["02876657", "02880940", "02942699", "02946921", "03642806", "03797390"]
    seven = dataset_config_from_dict(dict(DATA, categories=[*NOCS_NAMES, "teapot"]))
    assert seven.category_set.names[-1] == "teapot" and to_dict(seven)["categories"][-1] == "teapot"
    assert seven.category_set.categories[-1].synset_id.startswith("9") and len(seven.category_set[
        "teapot"].synset_id) == 8


@pytest.mark.parametrize("text,folds", [("none", 1), ("continuous", 0), ("4-fold", 4), ("2-fold", 2), ("6_fold", 6)])
def test_symmetries_parse(text, folds):
    assert Symmetry.parse(text).folds == folds and Symmetry.parse(str(Symmetry(folds))).folds == folds


@pytest.mark.parametrize("bad", ["1-fold", "fourfold", "y", "3fold"])
def test_a_symmetry_that_does_not_parse_is_one_line_naming_the_key(bad):
    with pytest.raises(UserError, match=r"data.categories\[0\].symmetry: symmetry .* does not parse"):
        dataset_config_from_dict(dict(DATA, categories=[{"name": "shoe", "generator": "datagen.shapes.mug",
                                                         "symmetry": bad, "size": [0.2, 0.3]}]))


def test_duplicate_and_unknown_names_and_bad_entries_are_one_line_each(tmp_path):
    with pytest.raises(UserError, match=r"data.categories\[2\]: duplicate category name 'can'"):
        dataset_config_from_dict(dict(DATA, categories=["can", "mug", "can"]))
    with pytest.raises(UserError, match="unknown category 'shoe'"):
        dataset_config_from_dict(dict(DATA, categories=["shoe"]))
    with pytest.raises(UserError, match="exactly one of generator"):
        dataset_config_from_dict(dict(DATA, categories=[{"name": "shoe"}]))
    with pytest.raises(UserError, match=r"unknown key 'data.categories\[0\].colour'"):
        dataset_config_from_dict(dict(DATA, categories=[{"name": "shoe", "colour": 1}]))
    with pytest.raises(UserError, match=r"size must be \[smallest, largest\]"):
        dataset_config_from_dict(dict(DATA, categories=[{"name": "shoe", "generator": "x", "symmetry": "none",
                                                         "size": [0.3, 0.2]}]))
    folder, twin = write_crate_folder(tmp_path / "crate"), write_crate_folder(tmp_path / "crate2")  # both 'crate'
    with pytest.raises(UserError, match=r"data.categories\[2\]: duplicate category name 'crate'"):
        dataset_config_from_dict(dict(DATA, categories=["bottle", {"meshes": str(folder)}, {"meshes": str(twin)}]))
    (folder / "category.yaml").write_text("name: crate\nsymmetry: none\nsize: [0.1, 0.2]\nup: z\n")
    with pytest.raises(UserError, match=r"category.yaml: key 'up' must be one of"):
        dataset_config_from_dict(dict(DATA, categories=[{"meshes": str(folder)}]))
    (folder / "category.yaml").write_text("name: crate\nsymmetry: none\nsize: [0.1, 0.2]\nup: +z\nfront: -z\n")
    with pytest.raises(UserError, match="must be perpendicular"):
        dataset_config_from_dict(dict(DATA, categories=[{"meshes": str(folder)}]))
    with pytest.raises(UserError, match="category mesh folder not found"):
        dataset_config_from_dict(dict(DATA, categories=[{"meshes": str(tmp_path / "none")}]))


def test_a_checkpoints_set_is_checked_by_names_symmetries_and_synsets():
    seven = resolve_categories((*NOCS_NAMES, "teapot"))
    assert CategorySet.from_description(seven.describe()).describe() == seven.describe()
    assert CategorySet.from_description(NOCS.describe()) is NOCS and CategorySet.from_description(None) is NOCS
    with pytest.raises(UserError, match=r"was made for the categories \[bottle, .*, teapot\], this config has"):
        NOCS.check_same(seven, "checkpoint x.pt")
    other = resolve_categories(({"name": "bottle", "generator": "datagen.shapes.bottle", "symmetry": "none",
                                 "size": [0.2, 0.3]},))
    bottle = resolve_categories(("bottle",))
    with pytest.raises(UserError, match="same names, other symmetries"):
        bottle.check_same(other, "checkpoint x.pt")


def test_teapot_instances_are_watertight_in_their_size_range_and_reproducible():
    from datagen.library import generate_instance

    cats = resolve_categories(("teapot",))
    lo, hi = BUILTIN["teapot"].size
    sizes = []
    for i in range(12):
        inst = generate_instance("teapot", "train", i, 0, cats)
        sizes.append(inst.meta.scale)
        assert {p.name for p in inst.shape.parts} == {"body", "lid", "knob", "spout", "handle"}
        for p in inst.shape.parts:
            assert trimesh.Trimesh(p.vertices, p.faces, process=True).is_watertight, p.name
        allv = np.concatenate([p.vertices for p in inst.shape.parts])
        assert np.allclose(allv.min(0) + allv.max(0), 0, atol=1e-9)
        assert np.isclose(np.linalg.norm(np.ptp(allv, 0)), 1.0)
        assert np.ptp(allv[:, 0]) > np.ptp(allv[:, 2])  # spout and handle lie along x
    assert lo <= min(sizes) and max(sizes) <= hi
    again = generate_instance("teapot", "train", 3, 0, cats)
    assert np.array_equal(again.points, generate_instance("teapot", "train", 3, 0, cats).points)
    # a new category's seed term leaves the six NOCS instance streams as they were
    assert BUILTIN["teapot"].seed_key > 1000 and [BUILTIN[n].seed_key for n in NOCS_NAMES] == list(range(6))


def test_a_mesh_folder_is_normalised_into_nocs_with_its_up_axis(tmp_path):
    from datagen.library import category_files, generate_instance

    folder = write_crate_folder(tmp_path / "crate")
    cats = resolve_categories((CategoryEntry(meshes=str(folder)),))
    files = category_files(cats["crate"])
    assert [p.name for p in files["val"]] == ["crate3.obj", "crate4.ply"] and len(files["train"]) == 3
    inst = generate_instance("crate", "train", 0, 0, cats)  # crate0: side 1, height 0.6 along the file's +z
    ext = np.asarray(inst.meta.extent)
    assert np.isclose(np.linalg.norm(ext), 1.0) and np.isclose(ext[0], ext[2])
    assert np.isclose(ext[1] / ext[0], 0.6)  # the file's +z became NOCS +y
    assert 0.18 <= inst.meta.scale <= 0.3 and inst.points.shape == (1024, 3)
    glb = generate_instance("crate", "train", 2, 0, cats)  # the GLB brings its own colour
    assert np.allclose(glb.shape.parts[0].material.base_color, (180 / 255, 120 / 255, 60 / 255), atol=0.01)
    # without lists: a seeded draw puts val_fraction of the files into val
    (folder / "category.yaml").write_text("name: crate\nsymmetry: 4-fold\nsize: [0.2, 0.3]\nval_fraction: 0.4\n")
    drawn = category_files(resolve_categories((CategoryEntry(meshes=str(folder)),))["crate"])
    assert len(drawn["val"]) == 2 and len(drawn["train"]) == 3
    assert not {p.name for p in drawn["val"]} & {p.name for p in drawn["train"]}


def test_bad_meshes_are_one_line_naming_the_file_and_nothing_is_written(tmp_path):
    from datagen.library_cli import make_meshes

    folder = write_crate_folder(tmp_path / "crate", n=3, val=[], val_fraction=0.0)
    cats = resolve_categories((CategoryEntry(meshes=str(folder)),))
    lib = tmp_path / "lib"
    with pytest.raises(UserError, match=r"has 3 train meshes, 4 asked for"):
        make_meshes("all", "train", 4, lib, categories=cats)
    assert not lib.exists()
    (folder / "crate1.ply").write_bytes(b"ply\nthis is not a mesh\n")
    with pytest.raises(UserError, match=r"crate1.ply does not load|crate1.ply holds no triangles"):
        make_meshes("all", "train", 3, lib, categories=cats)
    assert not lib.exists()
    box = trimesh.creation.box(extents=(1, 1, 1))
    nan = trimesh.Trimesh(np.where(np.arange(8)[:, None] == 3, np.nan, box.vertices), box.faces, process=False)
    (folder / "crate1.ply").write_bytes(nan.export(file_type="ply"))
    with pytest.raises(UserError, match=r"crate1.ply has non-finite vertices"):
        make_meshes("all", "train", 3, lib, categories=cats)
    flat = trimesh.Trimesh(box.vertices * [1, 1, 0], box.faces, process=False)  # every face of area 0 or flat
    (folder / "crate1.ply").write_bytes(flat.export(file_type="ply"))
    with pytest.raises(UserError, match=r"crate1.ply is degenerate: its box is|crate1.ply holds no triangles"):
        make_meshes("all", "train", 3, lib, categories=cats)
    line = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)  # one face of area 0
    (folder / "crate1.ply").write_bytes(line.export(file_type="ply"))
    with pytest.raises(UserError, match=r"crate1.ply holds no triangles with an area"):
        make_meshes("all", "train", 3, lib, categories=cats)
    (folder / "crate1.ply").write_bytes(trimesh.creation.box(extents=(1, 1, 1e-5)).export(file_type="ply"))
    with pytest.raises(UserError, match=r"crate1.ply is degenerate"):
        make_meshes("all", "train", 3, lib, categories=cats)
    assert not lib.exists()
    open_box = trimesh.creation.box(extents=(1, 1, 1))
    open_box.faces = open_box.faces[:-2]  # one side missing: an open box serves, drawn from both sides
    (folder / "crate1.ply").write_bytes(open_box.export(file_type="ply"))
    make_meshes("all", "train", 3, lib, categories=cats, progress=False)
    from datagen.library import generate_instance

    assert generate_instance("crate", "train", 1, 0, cats).shape.parts[0].double_sided


def test_nfold_canonical_target_is_the_same_for_every_equal_pose():
    from scipy.spatial.transform import Rotation

    from pipelines.data.samples import nfold_canonical, symmetric_canonical, target_symmetry

    rng = np.random.default_rng(0)
    for n in (2, 3, 4, 6):
        for R in Rotation.random(20, random_state=1).as_matrix():
            canon = []
            for j in range(n):
                a = 2 * np.pi * j / n
                Rj = R @ np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
                canon.append(Rj @ nfold_canonical(Rj, n))
            assert np.allclose(canon, canon[0], atol=1e-9)
    R = Rotation.random(random_state=rng.integers(1000)).as_matrix()
    assert np.allclose(target_symmetry(R, 1), np.eye(3)) and np.allclose(target_symmetry(R, 0), symmetric_canonical(R))


def _ry(a: float) -> np.ndarray:
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
    return m


def _random_pairs(rng, k):
    from scipy.spatial.transform import Rotation

    pred, gt = np.tile(np.eye(4), (k, 1, 1)), np.tile(np.eye(4), (k, 1, 1))
    for i in range(k):
        s = rng.uniform(0.1, 0.4)
        gt[i, :3, :3] = s * Rotation.random(random_state=int(rng.integers(1e6))).as_matrix()
        turn = _ry(2 * np.pi * int(rng.integers(4)) / 4)[:3, :3]  # an equal pose of a 4-fold object, mostly
        noise = Rotation.from_rotvec(rng.normal(0, 0.15, 3)).as_matrix()
        pred[i, :3, :3] = gt[i, :3, :3] @ turn @ noise * rng.uniform(0.9, 1.1)
        gt[i, :3, 3], pred[i, :3, 3] = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3) * 0.05 + gt[i, :3, 3]
    return pred, gt


def test_nfold_pose_errors_and_iou_against_a_loop_over_the_rotations():
    from pipelines.evaluation.iou import iou_3d, symmetric_iou_3d
    from pipelines.pose.geometry import pose_errors

    rng = np.random.default_rng(3)
    pred, gt = _random_pairs(rng, 30)
    size_p = np.tile(rng.uniform(0.5, 1.0, (30, 1)), (1, 3)) * [1.0, 0.7, 1.0]  # square footprint
    size_g = size_p * rng.uniform(0.9, 1.1, (30, 1))
    for n in (2, 4):
        folds = np.full(30, n)
        err = pose_errors(pred, gt, folds)
        iou = symmetric_iou_3d(pred, gt, size_p, size_g, folds, "corrected")
        for i in range(30):
            angles, ious = [], []
            for k in range(n):
                turned = pred[i] @ _ry(2 * np.pi * k / n)
                angles.append(pose_errors(turned[None], gt[i][None], np.array([False]))[0, 0])
                ious.append(iou_3d(turned[None], gt[i][None], size_p[i][None], size_g[i][None], "corrected")[0])
            assert np.isclose(err[i, 0], min(angles), atol=1e-6)
            assert np.isclose(iou[i], max(ious), atol=1e-6)
    # folds 1 and 0 are the old none / continuous cases
    assert np.array_equal(pose_errors(pred, gt, np.ones(30, int)), pose_errors(pred, gt, np.zeros(30, bool)))
    assert np.array_equal(pose_errors(pred, gt, np.zeros(30, int)), pose_errors(pred, gt, np.ones(30, bool)))


def test_symmetry_folds_follow_the_set():
    from pipelines.evaluation.protocol import is_symmetric, symmetry_folds

    cats = resolve_categories(("mug", "can", {"name": "crate", "generator": "datagen.shapes.bowl",
                                               "symmetry": "4-fold", "size": [0.2, 0.3]}))
    ids, hv = np.array([1, 1, 2, 3, 9]), np.array([1, 0, 1, 1, 1])
    assert symmetry_folds(ids, hv, cats).tolist() == [1, 0, 0, 4, 1]
    nocs_ids = np.array([1, 2, 3, 4, 5, 6, 6])
    assert is_symmetric(nocs_ids, np.array([1, 1, 1, 1, 1, 1, 0])).tolist() == [True, True, False, True, False,
                                                                                 False, True]


def test_built_in_names_keep_their_generator_and_the_six_written_out_are_the_default(tmp_path):
    with pytest.raises(UserError, match=r"'bottle' is a built-in category made by datagen.shapes.bottle"):
        dataset_config_from_dict(dict(DATA, categories=[{"name": "bottle", "generator": "mypkg.bottle",
                                                         "symmetry": "none", "size": [0.2, 0.3]}]))
    folder = write_crate_folder(tmp_path / "mug", name="mug")
    with pytest.raises(UserError, match=r"is named 'mug', a built-in category"):
        dataset_config_from_dict(dict(DATA, categories=[{"meshes": str(folder)}]))
    six = dataset_config_from_dict(dict(DATA, categories=list(NOCS_NAMES)))
    assert six.categories == () and "categories" not in to_dict(six) and six.category_set.is_nocs
    # the same names with another symmetry are not the NOCS set (and write their categories.json)
    other = dataset_config_from_dict(dict(DATA, categories=[*NOCS_NAMES[:-1], {
        "name": "mug", "generator": "datagen.shapes.mug", "symmetry": "continuous"}]))
    assert other.category_set.names == NOCS_NAMES and not other.category_set.is_nocs
    assert other.category_set["mug"].hidden_symmetric  # the mug's handle rule stays the mug's


def test_a_mesh_listed_twice_and_a_failing_generator_module_are_one_line(tmp_path, monkeypatch):
    from datagen.library_cli import make_meshes

    folder = write_crate_folder(tmp_path / "crate", val=["crate3.obj"], test=["crate3.obj"])
    with pytest.raises(UserError, match="crate3.obj is listed twice"):
        make_meshes("all", "train", 1, tmp_path / "lib", categories=resolve_categories(
            (CategoryEntry(meshes=str(folder)),)))
    (tmp_path / "badshapes.py").write_text("def generate(rng):\n    raise RuntimeError('no shoe today')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    cats = resolve_categories(({"name": "shoe", "generator": "badshapes", "symmetry": "none", "size": [0.2, 0.3]},))
    with pytest.raises(UserError, match=r"category 'shoe': badshapes.generate failed \(RuntimeError: no shoe today\)"):
        make_meshes("all", "train", 1, tmp_path / "lib", categories=cats)
    assert not (tmp_path / "lib").exists()


def test_per_category_keys_of_a_smaller_set_are_written_for_it_alone(tmp_path):
    import yaml

    from common.configtools import save_config
    from pipelines.config import load_pipeline_config
    from tests.helpers import REPO

    cfg = load_pipeline_config(REPO / "configs" / "tiny.yaml", ["data.categories=[bottle, mug]",
                                                               "train.category_weights.mug=2"])
    assert cfg.model.n_cat == 2 and cfg.train.category_weights.as_dict() == {"bottle": 1.0, "mug": 2.0}
    save_config(cfg, tmp_path / "config.yaml")
    assert yaml.safe_load((tmp_path / "config.yaml").read_text())["train"]["category_weights"] == {"bottle": 1.0,
                                                                                                  "mug": 2.0}
    again = load_pipeline_config(tmp_path / "config.yaml")
    assert again.train.category_weights == cfg.train.category_weights and again.categories.names == ("bottle", "mug")


def test_evaluate_results_refuses_class_ids_beyond_the_set(tmp_path):
    from pipelines.evaluation.protocol import evaluate_results
    from pipelines.evaluation.results import write_results

    eye = np.eye(4)[None]
    eye[0, :3, 3] = (0.1, 0.2, 1.0)  # in front of the camera
    write_results(tmp_path / "r" / "a.pkl", {
        "gt_class_ids": np.array([7]), "gt_bboxes": np.zeros((1, 4)), "gt_RTs": eye, "gt_scales": np.ones((1, 3)),
        "gt_handle_visibility": np.ones(1), "pred_class_ids": np.array([7]), "pred_bboxes": np.zeros((1, 4)),
        "pred_scores": np.ones(1), "pred_RTs": eye, "pred_scales": np.ones((1, 3))})
    with pytest.raises(UserError, match=r"ground truth of class id 7, but the category set has 6"):
        evaluate_results(tmp_path / "r", tmp_path / "m.json")
    seven = resolve_categories((*NOCS_NAMES, "teapot"))
    out = evaluate_results(tmp_path / "r", tmp_path / "m.json", seven)
    assert list(out["per_class"]) == list(seven.names) and out["per_class"]["teapot"]["3D50"] == 1.0
