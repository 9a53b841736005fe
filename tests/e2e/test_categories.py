"""A category set other than the NOCS six, end to end: seven categories (five of NOCS without the laptop, the
procedural teapot and ``crate`` from a folder of meshes the test writes) rendered, trained, detected,
evaluated and predicted; and a set that differs from a dataset's or a checkpoint's is one clear line."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from common.errors import UserError
from datagen import nocs_io
from pipelines.config import load_pipeline_config
from tests.category_meshes import write_crate_folder
from tests.helpers import DEPTH_DETECTOR, write_config

SEVEN = ("bottle", "bowl", "camera", "can", "mug", "teapot", "crate")


@pytest.fixture(scope="module")
def seven_world(tmp_path_factory):
    """Meshes, priors and frames of the tiny config with the seven categories; its config path."""
    from pipelines.data.prepare import ensure_dataset, ensure_meshes, ensure_priors

    folder = tmp_path_factory.mktemp("seven")
    crates = write_crate_folder(folder / "crate_meshes")
    path = write_config(folder, data={"categories": [*SEVEN[:-1], {"meshes": str(crates)}],
                                      "scene": {"min_objects": 4, "max_objects": 6, "max_distractors": 1,
                                                "clutter": [2, 4]}},
                        detector=DEPTH_DETECTOR)  # the demo's detector
    cfg = load_pipeline_config(path)
    assert cfg.categories.names == SEVEN and cfg.model.n_cat == 7
    ensure_meshes(cfg)
    ensure_priors(cfg)
    ensure_dataset(cfg, workers=1)
    return folder, path


def test_frames_of_the_set_carry_its_class_ids_synsets_and_exact_nocs(seven_world):
    folder, path = seven_world
    cfg = load_pipeline_config(path)
    root = cfg.dataset_root
    assert [c["name"] for c in json.loads((root / "categories.json").read_text())] == list(SEVEN)
    synsets = {cfg.categories.class_id(c.name): c.synset_id for c in cfg.categories}
    seen, residuals = set(), []
    K = json.loads((root / "intrinsics.json").read_text())
    for split in ("train", "val"):
        for prefix in (root / f"{split}_list.txt").read_text().split():
            f = nocs_io.load_frame(str(root / prefix))
            for line in nocs_io.read_meta(str(root / prefix) + "_meta.txt"):
                if line.class_id:
                    assert line.synset == synsets[line.class_id]
                    assert line.model_id.startswith(SEVEN[line.class_id - 1] + "_")
            lab = f.label
            P = nocs_io.back_project(f.depth_mm, np.array([[K["fx"], 0, K["cx"]], [0, K["fy"], K["cy"]], [0, 0, 1]]))
            for k, iid in enumerate(lab["instance_ids"]):
                c = int(lab["class_ids"][k])
                seen.add(SEVEN[c - 1])
                if SEVEN[c - 1] in ("teapot", "crate"):  # the new ones: label pose x NOCS map = depth
                    m = (f.mask == iid) & (f.depth_mm > 0)
                    s, R, t = float(lab["scales"][k]), lab["rotations"][k].astype(np.float64), lab["translations"][k]
                    residuals.append(np.linalg.norm(P[m] - (s * f.nocs[m].astype(np.float64) @ R.T + t), axis=1))
    assert {"teapot", "crate"} <= seen and seen <= set(SEVEN)
    r = np.concatenate(residuals) * 1000.0
    assert len(r) > 500 and np.median(r) < 1.0 and np.percentile(r, 99) < 2.5


def test_train_eval_detect_and_predict_with_seven_categories(seven_world, tmp_path):
    from pipelines.checkpoints import read_checkpoint
    from pipelines.predict.user_frames import predict_frames

    folder, path = seven_world
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "run", "train-eval", "--config", str(path),
                           "--out", str(run)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert list(metrics["per_class"]) == list(SEVEN) and list(metrics["with_detections"]["per_class"]) == list(SEVEN)
    assert list(metrics["detection"]["segm"]["per_class"]) == list(SEVEN)
    assert list(metrics["errors"]) == list(SEVEN) and list(metrics["chamfer_x1e3"])[:7] == list(SEVEN)
    report = (run / "report.md").read_text()
    assert "| teapot |" in report and "| crate |" in report and "laptop" not in report.split("## Reconstruction")[0]
    for ckpt in ("last.pt", "detector_last.pt"):
        state = read_checkpoint(run / "checkpoints" / ckpt)
        assert [c["name"] for c in state["categories"]] == list(SEVEN)
    assert read_checkpoint(run / "checkpoints" / "detector_last.pt")["num_classes"] == 8
    # pipeline predict with the run's detector on the val frames given as plain RGB-D
    cfg = load_pipeline_config(path)
    inp = tmp_path / "in"
    for prefix in (cfg.dataset_root / "val_list.txt").read_text().split():
        (inp / prefix).parent.mkdir(parents=True, exist_ok=True)
        for suffix in ("color.png", "depth.png"):
            shutil.copy(f"{cfg.dataset_root / prefix}_{suffix}", f"{inp / prefix}_{suffix}")
    shutil.copy(cfg.dataset_root / "intrinsics.json", inp / "intrinsics.json")
    out = tmp_path / "poses"
    summary = predict_frames(run, inp, out, min_score=0.0, progress=False)
    assert summary.frames == 3 and not summary.failed and summary.names == SEVEN
    objects = [o for p in out.glob("**/*_poses.json") for o in json.loads(p.read_text())["objects"]]
    assert objects and all(o["category"] == SEVEN[o["class_id"] - 1] for o in objects)
    # the run folder copied alone to another machine: no mesh folder there, the same poses
    crates = folder / "crate_meshes"
    away = folder / "crate_meshes_elsewhere"
    robot = tmp_path / "robot" / "run"
    shutil.copytree(run, robot)
    crates.rename(away)
    try:
        with pytest.raises(UserError, match="category mesh folder not found"):
            load_pipeline_config(robot / "config.yaml")  # the config alone names the folder
        again = predict_frames(robot, inp, tmp_path / "poses_robot", min_score=0.0, progress=False)
    finally:
        away.rename(crates)
    assert again.frames == 3 and not again.failed and again.names == SEVEN
    for p in sorted(out.glob("**/*_poses.json")):
        mine = json.loads(p.read_text())["objects"]
        theirs = json.loads((tmp_path / "poses_robot" / p.relative_to(out)).read_text())["objects"]
        assert [o["category"] for o in theirs] == [o["category"] for o in mine]
        assert np.allclose([o["cam_T_obj"] for o in theirs], [o["cam_T_obj"] for o in mine], atol=1e-4)


def test_a_set_that_differs_from_the_datasets_or_the_checkpoints_is_one_line(seven_world, tiny_world, tmp_path):
    from pipelines.data.prepare import ensure_priors
    from pipelines.data.sources import train_sources
    from pipelines.training.loop import train

    folder, path = seven_world
    six = load_pipeline_config(write_config(tiny_world))
    seven = load_pipeline_config(path)
    other = load_pipeline_config(path, [f"dataset={six.dataset_root}"])  # seven categories, the six's frames
    with pytest.raises(UserError, match=r"the dataset .* was made for the categories \[bottle, bowl, camera, can, "
                                        r"laptop, mug\], this config has \[bottle, bowl, camera, can, mug, teapot, "
                                        r"crate\]"):
        train_sources(other)
    tiny = {"epochs": 1, "iters_per_epoch": 1, "batch_size": 2, "val_frames": 0}
    run = tmp_path / "run"
    seven_small = load_pipeline_config(path, [f"train.{k}={v}" for k, v in tiny.items()])
    train(seven_small, run, ensure_priors(seven_small)[0], progress=False)
    six_small = load_pipeline_config(write_config(tiny_world), [f"train.{k}={v}" for k, v in tiny.items()]
                                     + ["train.epochs=2"])
    with pytest.raises(UserError, match=r"checkpoint .*last.pt was made for the categories \[bottle, .*crate\], "
                                        r"this config has \[bottle, bowl, camera, can, laptop, mug\]"):
        train(six_small, run, ensure_priors(six_small)[0], resume=True, progress=False)
    assert seven.categories.names == SEVEN
    with pytest.raises(UserError, match=r"model.n_cat is 5 but data.categories has 7"):
        load_pipeline_config(path, ["model.n_cat=5"])
    with pytest.raises(UserError, match=r"train.sources\[0\]: camera data holds the six NOCS categories"):
        load_pipeline_config(path, ["train.sources=[{kind: camera, root: x}]"])
    with pytest.raises(UserError, match=r"train.category_weights.laptop: 'laptop' is not a category"):
        load_pipeline_config(path, ["train.category_weights.laptop=2"])
    w = load_pipeline_config(path, ["train.category_weights.crate=3"]).train.category_weights
    assert w.as_tuple(SEVEN) == (1, 1, 1, 1, 1, 1, 3)
