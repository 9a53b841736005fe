"""`pipeline run train-eval` on the tiny config: every report file, resume, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from common.errors import UserError
from pipelines.checkpoints import load_model, read_checkpoint
from pipelines.config import load_pipeline_config
from pipelines.data.prepare import ensure_priors
from pipelines.training.loop import train
from tests.helpers import TINY, ground_truth_items, write_config

REPORT_FILES = ("config.yaml", "metrics.json", "report.md", "ap_iou.png", "ap_rotation.png", "ap_translation.png",
                "train_log.csv", "checkpoints/last.pt", "boxes_0.png", "boxes_1.png")
KEYS = {"3D25", "3D50", "3D75", "5deg2cm", "5deg5cm", "5deg10cm", "10deg2cm", "10deg5cm", "10deg10cm"}


def test_train_eval_writes_every_report_file_and_resumes(tiny_world, tmp_path):
    cfg_path = write_config(tiny_world)
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "run", "train-eval", "--config", str(cfg_path),
                           "--out", str(run)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in REPORT_FILES:
        assert (run / name).is_file(), name
    metrics = json.loads((run / "metrics.json").read_text())
    assert set(metrics["published"]) == KEYS and set(metrics["corrected"]) == KEYS
    assert metrics["images"] == TINY["data"]["splits"]["val"]["frames"]
    assert set(metrics["per_class"]) == {"bottle", "bowl", "camera", "can", "laptop", "mug"}
    assert all(0.0 <= v <= 1.0 for v in metrics["published"].values())
    assert len(list((run / "results").glob("*.pkl"))) == metrics["images"]
    report = (run / "report.md").read_text()
    assert "CAMERA25 (paper)" in report and "corrected" in report
    assert "- Pose recovery: Umeyama + RANSAC (the paper's)." in report and metrics["run"]["scale_check"] is False
    assert "unrefined" not in metrics and "before the refinement" not in report
    # the detection stage (the tiny config has a detector): detections of every eval frame, poses on them,
    # COCO AP, both pose tables and pictures of the detected masks
    n_val = TINY["data"]["splits"]["val"]["frames"]
    assert len(list((run / "detections").glob("results_val_*.pkl"))) == n_val
    assert len(list((run / "results_detections").glob("*.pkl"))) == n_val
    assert set(metrics["with_detections"]["published"]) == KEYS
    assert {"bbox", "segm"} <= set(metrics["detection"]) and 0 <= metrics["detection"]["segm"]["AP50"] <= 1
    assert "detections (the paper's protocol)" in report and "ground-truth masks" in report and "COCO AP" in report
    assert (run / "detections_0.png").is_file() and (run / "checkpoints" / "detector_last.pt").is_file()
    # a second run skips training (the checkpoint is complete) and evaluates again, here with the scale check
    before = (run / "checkpoints" / "last.pt").stat().st_mtime_ns
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "run", "train-eval", "--config", str(cfg_path),
                           "--out", str(run), "--set", "eval.scale_check=true"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "train: complete, skipped" in proc.stdout and "detector: complete, skipped" in proc.stdout
    assert (run / "checkpoints" / "last.pt").stat().st_mtime_ns == before
    metrics = json.loads((run / "metrics.json").read_text())
    run_facts, wd = metrics["run"], metrics["with_detections"]
    assert run_facts["scale_check"] is True and 0 <= run_facts["scales_corrected"] <= run_facts["eval_instances"]
    assert run_facts["size_range"] == "within the checkpoint's training sizes"
    assert (f"each scale checked against the depth image (pipelines/pose/scale_check.py, not in the paper; within the "
            f"checkpoint's training sizes): {run_facts['scales_corrected']} of {run_facts['eval_instances']} corrected "
            f"with ground-truth masks, {wd['scales_corrected']} of {wd['instances']} on detections.") in \
        (run / "report.md").read_text()
    # the checkpoint carries its training sizes (pipelines/data/size_prior.py), for pipeline predict on a user's frames
    from pipelines.data.size_prior import checkpoint_size_range, training_size_range
    from pipelines.data.sources import train_sources

    stored = checkpoint_size_range(read_checkpoint(run / "checkpoints" / "last.pt"), "last.pt")
    np.testing.assert_array_equal(stored, training_size_range(train_sources(load_pipeline_config(cfg_path))))
    # eval.size_range false: the depth alone decides; eval.refine: then each pose is refined against the depth
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "eval", "--config", str(cfg_path), "--out", str(run),
                           "--set", "eval.scale_check=true", "--set", "eval.size_range=false",
                           "--set", "eval.refine=true", "--set", "eval.refine_span_deg.laptop=90",
                           "--set", "eval.reject_frayed=true"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads((run / "metrics.json").read_text())
    facts, wd = metrics["run"], metrics["with_detections"]
    assert facts["size_range"] == "no size range: eval.size_range is false"
    assert facts["refine"] is True and 0 <= facts["poses_turned"] <= facts["eval_instances"]
    assert facts["refine_span_deg"] == {"bottle": 180, "bowl": 180, "camera": 180, "can": 180, "laptop": 90, "mug": 180}
    assert facts["refine_support"] is True  # on by default with the refinement
    assert (f"; then each pose refined against the depth, a heading search and ICP (pipelines/pose/refine.py, not in "
            f"the paper, upright categories about the support plane's normal (pipelines/pose/support.py); laptop's "
            f"search within 90° of the network's heading): {facts['poses_turned']} of "
            f"{facts['eval_instances']} turned by more than 15° with ground-truth masks, {wd['poses_turned']} of "
            f"{wd['instances']} on detections; each mask's frayed edge left out of the network's points "
            f"(pipelines/data/frayed.py).") in (run / "report.md").read_text()
    assert facts["reject_frayed"] is True
    # the poses before the refinement are scored beside: they are the poses of the same run without it
    report = (run / "report.md").read_text()
    assert "| camera, before the refinement |" in report and "ground-truth masks, before the refinement" in report
    assert set(metrics["unrefined"]["per_class"]) == set(metrics["per_class"]) and wd["unrefined"]["published"]
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "eval", "--config", str(cfg_path), "--out", str(run),
                           "--set", "eval.scale_check=true", "--set", "eval.size_range=false",
                           "--set", "eval.refine=false", "--set", "eval.reject_frayed=true"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    plain = json.loads((run / "metrics.json").read_text())
    assert plain["published"] == metrics["unrefined"]["published"]
    assert plain["with_detections"]["per_class"] == wd["unrefined"]["per_class"]


def quick_config(folder, **train):
    """The tiny config with a 32 px, 64-point model and one-step epochs; ``train`` updates its train section."""
    return load_pipeline_config(write_config(folder, model={"img_size": 32, "n_pts": 64},
                                             train={"epochs": 1, "iters_per_epoch": 1, "batch_size": 2,
                                                    "val_frames": 0, **train}))


def test_resumed_training_equals_uninterrupted(tiny_world, tmp_path):
    cfg = quick_config(tiny_world, epochs=2)
    priors, _ = ensure_priors(cfg)
    train(cfg, tmp_path / "straight", priors, progress=False)
    train(quick_config(tiny_world), tmp_path / "resumed", priors, progress=False)  # "interrupted" after epoch 1
    assert read_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")["epoch"] == 0
    train(cfg, tmp_path / "resumed", priors, resume=True, progress=False)
    a = read_checkpoint(tmp_path / "straight" / "checkpoints" / "last.pt")
    b = read_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")
    assert a["epoch"] == b["epoch"] == 1
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=1e-6)
    net, mcfg, _ = load_model(tmp_path / "resumed" / "checkpoints" / "last.pt")  # from the file alone
    assert mcfg == cfg.model and not net.training


def test_time_budget_ends_the_run_at_a_step_within_its_epoch(tiny_world, tmp_path):
    """A budget far shorter than one epoch: the epoch is cut at the step that reaches it, and saved."""
    import time

    cfg = quick_config(tiny_world, iters_per_epoch=2000, epochs=2, time_budget_min=0.05)  # 3 s of steps
    priors, _ = ensure_priors(cfg)
    run = tmp_path / "cut"
    t0 = time.perf_counter()
    res = train(cfg, run, priors, progress=False)
    assert time.perf_counter() - t0 < 60  # 2000 steps would take minutes
    assert res.stopped_by_budget and res.epochs == 1
    state = read_checkpoint(run / "checkpoints" / "last.pt")
    assert state["epoch"] == 0 and 1 <= state["history"][0]["steps"] < 2000
    assert state["history"][0]["seconds"] >= 3.0
    res = train(cfg, run, priors, resume=True, progress=False)  # spent: nothing more is trained
    assert res.stopped_by_budget and read_checkpoint(run / "checkpoints" / "last.pt")["history"] == state["history"]


def test_time_budget_counts_the_epochs_of_earlier_invocations(tiny_world, tmp_path):
    cfg = quick_config(tiny_world)
    priors, _ = ensure_priors(cfg)
    run = tmp_path / "budget"
    train(cfg, run, priors, progress=False)
    last = run / "checkpoints" / "last.pt"
    state = read_checkpoint(last)
    state["history"][0]["seconds"] = 90.0  # as if the first epoch had taken 1.5 minutes
    torch.save(state, last)
    res = train(quick_config(tiny_world, epochs=3, time_budget_min=1.0), run, priors, resume=True, progress=False)
    assert res.stopped_by_budget and res.epochs == 1
    assert read_checkpoint(last)["epoch"] == 0  # nothing more was trained
    res = train(quick_config(tiny_world, epochs=3, time_budget_min=60), run, priors, resume=True, progress=False)
    assert not res.stopped_by_budget and res.epochs == 3


def test_non_finite_loss_stops_with_clear_error_and_keeps_checkpoint(tiny_world, tmp_path):
    cfg = quick_config(tiny_world, epochs=2)
    priors, _ = ensure_priors(cfg)
    run = tmp_path / "nan"
    train(quick_config(tiny_world), run, priors, progress=False)
    good = (run / "checkpoints" / "last.pt").read_bytes()
    bad = priors.copy()
    bad[:] = np.nan
    with pytest.raises(UserError, match="non-finite loss at epoch 2.*last good checkpoint is .*last.pt"):
        train(cfg, run, bad, resume=True, progress=False)
    assert (run / "checkpoints" / "last.pt").read_bytes() == good


def test_checkpoint_of_another_architecture_is_one_clear_error(tiny_world, tmp_path):
    cfg = quick_config(tiny_world)
    priors, _ = ensure_priors(cfg)
    run = tmp_path / "arch"
    train(cfg, run, priors, progress=False)
    state = read_checkpoint(run / "checkpoints" / "last.pt")
    state["model_config"]["point"] = "mlp"
    torch.save(state, tmp_path / "other.pt")
    with pytest.raises(UserError, match="from another architecture"):
        load_model(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(UserError, match="does not load"):
        load_model(tmp_path / "junk.pt")


def test_missing_or_empty_data_folder_is_one_clear_error(tmp_path):
    from pipelines.data.frames import open_source

    with pytest.raises(UserError, match="data folder not found"):
        open_source(tmp_path / "none", "train")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="not a rendered dataset"):
        open_source(tmp_path / "empty", "train")
    (tmp_path / "CAMERA").mkdir()
    with pytest.raises(UserError, match="frame list not found"):
        open_source(tmp_path, "train", "camera")
    cfg = write_config(tmp_path, train={"sources": [{"kind": "camera", "root": str(tmp_path / "nothing")}]})
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "train", "--config", str(cfg), "--out",
                           str(tmp_path / "r")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error: data folder not found")


def test_bad_config_names_key_and_file(tmp_path):
    cfg = write_config(tmp_path, train={"epochz": 3})
    with pytest.raises(UserError, match=r"config_0\.yaml: unknown key 'train\.epochz'"):
        load_pipeline_config(cfg)
    cfg = write_config(tmp_path, model={"rgb": "resnet"})
    with pytest.raises(UserError, match="ModelConfig.rgb must be one of"):
        load_pipeline_config(cfg)


def test_set_overrides_reach_the_config_and_are_checked(tmp_path):
    cfg = write_config(tmp_path)
    got = load_pipeline_config(cfg, ["model.rgb=psp", "train.lr=3e-4", "data.splits.train.frames=7"])
    assert (got.model.rgb, got.train.lr, got.data.splits["train"].frames) == ("psp", 3e-4, 7)
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "eval", "--config", str(cfg),
                           "--set", "model.rgbx=psp"], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "unknown key 'model.rgbx'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_detections_replace_ground_truth_masks(tiny_world, tmp_path):
    """Mask R-CNN results in SPD's layout drive the predictions: their classes, boxes and scores."""
    import pickle

    from datagen.nocs_io import read_label, read_mask
    from pipelines.data.frames import detections_path, open_source
    from pipelines.evaluation.predictions import predict_dataset
    from pipelines.evaluation.protocol import evaluate

    over = {"train": {"epochs": 1, "iters_per_epoch": 1, "batch_size": 2, "val_frames": 0},
            "model": {"img_size": 32, "n_pts": 64}}
    cfg = load_pipeline_config(write_config(tiny_world, **over))
    priors, _ = ensure_priors(cfg)
    res = train(cfg, tmp_path / "det", priors, progress=False)
    net, mcfg, _ = load_model(res.checkpoint)
    source = open_source(cfg.dataset_root, "val")
    det_dir = tmp_path / "mrcnn"
    det_dir.mkdir()
    for prefix in source.prefixes:
        lab = read_label(source.root / (prefix + "_label.pkl"))
        mask = read_mask(source.root / (prefix + "_mask.png"))
        n = len(lab["instance_ids"])
        det = {"class_ids": np.asarray(lab["class_ids"]), "rois": np.asarray(lab["bboxes"]),
               "scores": np.linspace(0.9, 0.5, n), "masks": np.stack([mask == i for i in lab["instance_ids"]], -1)}
        (detections_path(det_dir, prefix)).write_bytes(pickle.dumps(det, protocol=2))
    s = predict_dataset(net, source, priors, mcfg.img_size, mcfg.n_pts, detections=det_dir, progress=False)
    assert s.frames == len(source.prefixes)
    for r in s.results:
        assert len(r["pred_scores"]) >= 1 and np.all(r["pred_scores"] < 1.0)
    assert set(evaluate(s.results)) == {"published", "corrected"}
    missing = tmp_path / "none"
    missing.mkdir()
    with pytest.raises(UserError, match="detections file not found"):
        predict_dataset(net, source, priors, mcfg.img_size, mcfg.n_pts, detections=missing, progress=False)


def test_ground_truth_nocs_round_trip_scores_perfectly(tiny_world):
    """render -> decode coord and depth -> back-project -> Umeyama pose -> NOCS metrics: AP 1 everywhere."""
    from pipelines.evaluation.protocol import evaluate
    from pipelines.evaluation.results import instance_ground_truth
    from pipelines.pose.umeyama_ransac import recover_pose

    results = []
    rng = np.random.default_rng(0)
    for source, item in ground_truth_items(tiny_world):
        lab, kept = item["label"], item["kept"]
        gts = [instance_ground_truth(lab, i, source.models) for i in range(len(lab["instance_ids"]))]
        est = [recover_pose(s["nocs"], s["points"], s["raw_choose"], s["model"], rng) for s in item["samples"]]
        keep = [i for i in range(len(gts)) if i in kept]  # GTs under 64 pixels have no prediction
        results.append({
            "gt_class_ids": np.asarray(lab["class_ids"])[keep], "gt_bboxes": np.asarray(lab["bboxes"])[keep],
            "gt_RTs": np.stack([gts[i][0] for i in keep]), "gt_scales": np.stack([gts[i][1] for i in keep]),
            "gt_handle_visibility": np.asarray(lab["handle_visibility"])[keep],
            "pred_class_ids": np.asarray(lab["class_ids"])[kept], "pred_bboxes": np.asarray(lab["bboxes"])[kept],
            "pred_scores": np.ones(len(kept)), "pred_RTs": np.stack([e.sRT for e in est]),
            "pred_scales": np.stack([e.size for e in est])})
    metrics = evaluate(results)
    for formula, m in metrics.items():
        for c, cat in enumerate(m.classes):
            if m.n_gt[c]:
                assert m.summary(cat)["3D75"] == 1.0 and m.summary(cat)["5deg2cm"] == 1.0, (formula, cat)
    assert (metrics["published"].n_gt > 0).sum() >= 4  # most categories appear in the tiny frames
    assert metrics["published"].n_gt[list(metrics["published"].classes).index("mug")] > 0  # mugs round-trip too


def _spd_label(source, prefix: str) -> dict:
    """The frame's _label.pkl as SPD's preprocessing writes it, from the plain NOCS pose of each object
    (kept in _gt_info.json) and mug_meta.pkl: mugs get scales s / s0, translations t - s R T0 and
    poses [(s / s0) R | t - s R T0]; the other keys are copied."""
    from datagen.nocs_io import read_label

    base = str(source.root / prefix)
    ours = read_label(base + "_label.pkl")
    plain = {o["inst_id"]: np.asarray(o["cam_T_obj"], dtype=np.float64)
             for o in json.loads(Path(base + "_gt_info.json").read_text())["objects"] if "cam_T_obj" in o}
    lab = {k: ours[k] for k in ("instance_ids", "class_ids", "bboxes", "model_list", "handle_visibility", "size")}
    scales, rotations, translations, poses = [], [], [], []
    for iid, cid, name in zip(ours["instance_ids"], ours["class_ids"], ours["model_list"]):
        sR, t = plain[iid][:3, :3], plain[iid][:3, 3]
        s = np.cbrt(np.linalg.det(sR))
        R = sR / s
        if cid == 6:
            T0, s0 = source.mug_meta[name]
            t = t - s * R @ np.asarray(T0)
            s = s / s0
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = s * R, t
        scales.append(s), rotations.append(R), translations.append(t), poses.append(pose)
    lab.update(scales=np.array(scales, np.float32), rotations=np.array(rotations, np.float32),
               translations=np.array(translations, np.float32), poses=np.array(poses, np.float32))
    return lab


def test_camera25_layout_reads_like_the_rendered_frames(tiny_world, tmp_path):
    """The same frames laid out as SPD's CAMERA25 (composed 3-channel depth, camera_<split>.pkl, mug labels
    written as SPD's preprocessing writes them) give the same samples as the rendered frames."""
    import pickle
    import shutil

    import cv2

    from pipelines.data.datasets import EvalDataset
    from pipelines.data.frames import open_source

    cfg = load_pipeline_config(write_config(tiny_world))
    priors, _ = ensure_priors(cfg)
    ours = open_source(cfg.dataset_root, "val")
    root = tmp_path / "NOCS"
    (root / "CAMERA").mkdir(parents=True)
    (root / "obj_models").mkdir()
    for prefix in ours.prefixes:
        dst = root / "CAMERA" / prefix
        dst.parent.mkdir(parents=True, exist_ok=True)
        for suffix in ("color.png", "mask.png", "coord.png", "meta.txt"):
            shutil.copy(str(ours.root / prefix) + "_" + suffix, str(dst) + "_" + suffix)
        (Path(str(dst) + "_label.pkl")).write_bytes(pickle.dumps(_spd_label(ours, prefix), protocol=2))
        depth = cv2.imread(str(ours.root / prefix) + "_depth.png", cv2.IMREAD_UNCHANGED).astype(np.int64)
        composed = np.zeros(depth.shape + (3,), np.uint8)  # NOCS load_depth: ch1 * 256 + ch2 of BGR, 32001 = none
        d = np.where(depth > 0, depth, 32001)
        composed[..., 1], composed[..., 2] = d // 256, d % 256
        cv2.imwrite(str(dst) + "_depth.png", composed)
    (root / "CAMERA" / "val_list.txt").write_text("\n".join(ours.prefixes) + "\n")
    (root / "obj_models" / "camera_val.pkl").write_bytes(pickle.dumps(ours.models, protocol=2))
    (root / "obj_models" / "mug_meta.pkl").write_bytes(pickle.dumps(ours.mug_meta, protocol=2))
    camera = open_source(root, "val", "camera")
    assert camera.K == (577.5, 577.5, 319.5, 239.5)
    a, b = EvalDataset(ours, priors, 64, 128), EvalDataset(camera, priors, 64, 128)
    for k in range(len(a)):
        x, y = a[k], b[k]
        assert x["kept"] == y["kept"]
        for sx, sy in zip(x["samples"], y["samples"]):
            np.testing.assert_array_equal(sx["raw_choose"], sy["raw_choose"])
            # symmetric classes: nocs @ S with S from each label's R (float32 vs the float64 plain pose)
            np.testing.assert_allclose(sx["nocs"], sy["nocs"], atol=1e-6)
            np.testing.assert_allclose(sx["points"][:, 2], sy["points"][:, 2])  # same depth; x, y follow K
            for key in ("cat_id", "model"):
                np.testing.assert_array_equal(sx[key], sy[key])
            for key in ("scale", "rotation", "translation"):
                np.testing.assert_allclose(sx[key], sy[key], atol=1e-6)
            np.testing.assert_allclose(sx["sRT"], sy["sRT"], atol=1e-6)
    assert any(int(s["cat_id"]) == 5 for k in range(len(a)) for s in a[k]["samples"]), "no mug in the frames"


def test_a_checkpoint_scored_with_other_priors_is_one_clear_error(tiny_world, tmp_path):
    """The assignment head has one channel per prior point: other priors would give a silent wrong result."""
    from pipelines.run import evaluate_run

    cfg = load_pipeline_config(write_config(tiny_world, detector=None, model={"img_size": 32, "n_pts": 64},
                                            train={"epochs": 1, "iters_per_epoch": 1, "batch_size": 2,
                                                   "val_frames": 0}))
    priors, _ = ensure_priors(cfg)
    run = tmp_path / "priors_run"
    train(cfg, run, priors, progress=False)
    assert read_checkpoint(run / "checkpoints" / "last.pt")["priors_sha"]
    with pytest.raises(UserError, match="trained with other priors"):
        evaluate_run(cfg, run, priors[:, ::-1].copy(), "", {}, progress=False)


def test_learning_rate_schedules():
    from pipelines.config import TrainConfig
    from pipelines.training.schedule import pose_net_lr

    step = TrainConfig(lr=1e-3, lr_step_epochs=4, lr_gamma=0.5)
    assert [pose_net_lr(step, 0, e, 0.0) for e in (0, 3, 4, 9)] == [1e-3, 1e-3, 5e-4, 2.5e-4]
    cos = TrainConfig(lr=1e-3, schedule="cosine", final_lr_ratio=0.01, warmup_iters=10)
    assert pose_net_lr(cos, 0, 0, 0.0) == pytest.approx(1e-5)  # warm-up from lr / 100
    assert pose_net_lr(cos, 5, 0, 0.0) == pytest.approx(1e-3 * (0.01 + 0.99 * 0.5))
    assert pose_net_lr(cos, 100, 3, 0.0) == pytest.approx(1e-3)
    assert pose_net_lr(cos, 100, 3, 0.5) == pytest.approx(1e-3 * (0.01 + 0.99 * 0.5))
    assert pose_net_lr(cos, 100, 3, 1.0) == pose_net_lr(cos, 100, 3, 7.0) == pytest.approx(1e-5)  # past the budget
    with pytest.raises(ValueError, match="final_lr_ratio"):
        TrainConfig(final_lr_ratio=0.0)


def test_cosine_schedule_over_steps_reaches_its_floor(tiny_world, tmp_path):
    import csv

    cfg = quick_config(tiny_world, epochs=3, iters_per_epoch=2, schedule="cosine", lr=1e-3, final_lr_ratio=0.1)
    priors, _ = ensure_priors(cfg)
    train(cfg, tmp_path / "cosine", priors, progress=False)
    lrs = [float(r["lr"]) for r in csv.DictReader((tmp_path / "cosine" / "train_log.csv").open())]
    assert len(lrs) == 3 and lrs[0] > lrs[1] > lrs[2] >= 1e-4  # the last step of each epoch, falling


def test_train_eval_after_training_elsewhere_reports_the_checkpoints_minutes(tiny_world, tmp_path):
    """As after a torchrun training: train-eval finds the checkpoint finished and reports its epochs' time."""
    from pipelines.run import run_train_eval

    cfg_path = write_config(tiny_world, model={"img_size": 32, "n_pts": 64}, detector=None,
                            train={"epochs": 1, "iters_per_epoch": 1, "batch_size": 2, "val_frames": 0})
    cfg = load_pipeline_config(cfg_path)
    priors, _ = ensure_priors(cfg)
    run = tmp_path / "trained_elsewhere"
    train(cfg, run, priors, progress=False)
    seconds = read_checkpoint(run / "checkpoints" / "last.pt")["history"][0]["seconds"]
    run_train_eval(cfg_path, out=run, progress=False)
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["run"]["train_minutes"] >= seconds / 60 > 0


def test_a_changed_training_config_trains_anew_and_keeps_the_old_checkpoint(tiny_world, tmp_path):
    """A run folder trained to the end with one recipe is not resumed by another: that checkpoint is kept beside
    and the new recipe trains from its first step (it would otherwise find the old one complete)."""
    from pipelines.run import run_train_eval

    quick = {"epochs": 1, "iters_per_epoch": 1, "batch_size": 2, "val_frames": 0}
    first = write_config(tiny_world, model={"img_size": 32, "n_pts": 64}, detector=None, train=quick)
    run = tmp_path / "run"
    run_train_eval(first, out=run, progress=False)
    old_hash = json.loads((run / "train_done.json").read_text())["config_hash"]
    old = read_checkpoint(run / "checkpoints" / "last.pt")["model"]
    second = write_config(tiny_world, model={"img_size": 32, "n_pts": 64}, detector=None, train={**quick, "lr": 0.01})
    run_train_eval(second, out=run, progress=False)
    done = json.loads((run / "train_done.json").read_text())
    assert done["complete"] and done["config_hash"] != old_hash
    kept = run / "checkpoints" / f"last-{old_hash[:8]}.pt"
    new = read_checkpoint(run / "checkpoints" / "last.pt")
    assert all(torch.equal(v, old[k]) for k, v in read_checkpoint(kept)["model"].items())
    assert not all(torch.equal(v, old[k]) for k, v in new["model"].items())
    assert load_pipeline_config(second).train.lr == new["config"]["train"]["lr"]
