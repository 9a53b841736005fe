"""`pipeline predict` on the tiny rendered frames given as a user's plain RGB-D input (labels hidden)."""

from __future__ import annotations

import json
import pickle
import re
import shutil

import cv2
import numpy as np
import pytest

from common.errors import UserError
from pipelines.config import load_pipeline_config
from pipelines.data.prepare import ensure_priors
from tests.helpers import write_config


@pytest.fixture(scope="module")
def run_folder(tiny_world, tmp_path_factory):
    """A run folder as train-eval leaves it: config.yaml, priors.npy, pose and detector checkpoints."""
    from common.configtools import save_config
    from pipelines.detection.train import train_detector
    from pipelines.training.loop import train

    cfg = load_pipeline_config(write_config(tiny_world, model={"img_size": 32, "n_pts": 64},
                                            train={"epochs": 1, "iters_per_epoch": 1, "batch_size": 2,
                                                   "val_frames": 0}))
    run = tmp_path_factory.mktemp("predict_run")
    priors, _ = ensure_priors(cfg)
    train(cfg, run, priors, progress=False)
    train_detector(cfg, run, progress=False)
    save_config(cfg, run / "config.yaml")
    np.save(run / "priors.npy", priors)
    return cfg, run, priors


@pytest.fixture()
def plain_input(run_folder, tmp_path):
    """The val frames as plain input: colour, depth and intrinsics.json only; GT masks as a detections folder."""
    from pipelines.data.frames import detections_path, open_source
    from tests.helpers import gt_detections_of

    cfg, _, _ = run_folder
    source = open_source(cfg.dataset_root, "val")
    inp, masks = tmp_path / "in", tmp_path / "masks"
    masks.mkdir()
    for prefix in source.prefixes:
        dst = inp / prefix
        dst.parent.mkdir(parents=True, exist_ok=True)
        for suffix in ("color.png", "depth.png"):
            shutil.copy(f"{source.root / prefix}_{suffix}", f"{dst}_{suffix}")
        detections_path(masks, prefix).write_bytes(pickle.dumps(gt_detections_of(source, prefix), protocol=2))
    shutil.copy(source.root / "intrinsics.json", inp / "intrinsics.json")
    return source, inp, masks


def test_poses_equal_those_of_eval_for_the_same_checkpoint_and_masks(run_folder, plain_input, tmp_path):
    from pipelines.checkpoints import load_model
    from pipelines.evaluation.predictions import predict_dataset
    from pipelines.predict.user_frames import predict_frames

    cfg, run, priors = run_folder
    source, inp, masks = plain_input
    s = predict_frames(run, inp, tmp_path / "out", masks=str(masks), progress=False)
    assert s.frames == len(source.prefixes) and not s.failed
    net, mcfg, _ = load_model(run / "checkpoints" / "last.pt")
    ref = predict_dataset(net, source, priors, mcfg.img_size, mcfg.n_pts, detections=masks, progress=False)
    total = 0
    for prefix, r in zip(source.prefixes, ref.results):
        doc = json.loads((tmp_path / "out" / f"{prefix}_poses.json").read_text())
        assert [o["class_id"] for o in doc["objects"]] == r["pred_class_ids"].tolist()
        for o, sRT, size in zip(doc["objects"], r["pred_RTs"], r["pred_scales"]):
            np.testing.assert_allclose(o["cam_T_obj"], sRT, atol=2e-6)
            np.testing.assert_allclose(o["size_nocs"], size, atol=2e-6)
            assert len(o["corners_cam"]) == 8 and len(o["corners_px"]) == 8 and len(o["mask_box"]) == 4
            # corner i has the signs of i's bits (x, y, z), 0 negative: the first -size / 2, the last +size / 2
            for i in (0, 5, 7):
                signs = np.array([(i >> 2) & 1, (i >> 1) & 1, i & 1]) * 2.0 - 1.0
                np.testing.assert_allclose(o["corners_cam"][i], sRT[:3, :3] @ (signs * size / 2) + sRT[:3, 3],
                                           atol=2e-6)
        total += len(doc["objects"])
        assert (tmp_path / "out" / f"{prefix}_poses.png").is_file()
        res = pickle.loads((tmp_path / "out" / "results" / f"{prefix.replace('/', '_')}.pkl").read_bytes())
        np.testing.assert_array_equal(res["pred_RTs"], r["pred_RTs"])
        assert len(res["gt_class_ids"]) == 0  # labels hidden: no ground truth
    assert total == ref.instances > 0 and sum(s.objects.values()) == total
    assert "frames/s" in s.table()


def test_a_run_with_the_scale_check_predicts_as_eval_does(run_folder, plain_input, tmp_path):
    """eval.scale_check and eval.refine in the run's config: pipeline predict checks the scales as eval does,
    within the checkpoint's training sizes, and refines the poses as eval does."""
    import dataclasses

    from common.configtools import save_config
    from pipelines.checkpoints import load_model
    from pipelines.data.size_prior import checkpoint_size_range
    from pipelines.evaluation.predictions import predict_dataset
    from pipelines.predict.user_frames import predict_frames

    cfg, run, priors = run_folder
    source, inp, masks = plain_input
    checked = tmp_path / "run"
    shutil.copytree(run, checked)
    save_config(dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, scale_check=True, refine=True)),
                checked / "config.yaml")
    s = predict_frames(checked, inp, tmp_path / "out", masks=str(masks), progress=False)
    assert s.frames == len(source.prefixes) and not s.failed
    net, mcfg, state = load_model(run / "checkpoints" / "last.pt")
    sizes = checkpoint_size_range(state, "last.pt")  # the training sizes the check keeps to travel in the checkpoint
    assert sizes is not None
    ref = predict_dataset(net, source, priors, mcfg.img_size, mcfg.n_pts, detections=masks, progress=False,
                          scale_check=True, size_range=sizes, refine=True)
    plain = predict_dataset(net, source, priors, mcfg.img_size, mcfg.n_pts, detections=masks, progress=False)
    # a one-step network's NOCS are collapsed: the check changes some of its scales, the refinement its rotations
    assert any(not np.allclose(a["pred_RTs"], b["pred_RTs"]) for a, b in zip(ref.results, plain.results))
    for prefix, r in zip(source.prefixes, ref.results):
        doc = json.loads((tmp_path / "out" / f"{prefix}_poses.json").read_text())
        assert len(doc["objects"]) == len(r["pred_RTs"])
        for o, sRT in zip(doc["objects"], r["pred_RTs"]):
            np.testing.assert_allclose(o["cam_T_obj"], sRT, atol=2e-6)
    # the depth stages in two worker processes: the same poses, the same files
    pooled = predict_dataset(net, source, priors, mcfg.img_size, mcfg.n_pts, detections=masks, progress=False,
                             scale_check=True, size_range=sizes, refine=True, pose_workers=2)
    for a, b in zip(pooled.results, ref.results, strict=True):
        np.testing.assert_array_equal(a["pred_RTs"], b["pred_RTs"])
    s2 = predict_frames(checked, inp, tmp_path / "out2", masks=str(masks), progress=False, pose_workers=2)
    assert s2.frames == s.frames and not s2.failed
    # --set eval.*: the run's pose recovery changed for this call alone, as eval would run it
    s3 = predict_frames(checked, inp, tmp_path / "out3", masks=str(masks), progress=False,
                        overrides=["eval.refine=false", "eval.reject_frayed=true"])
    assert s3.frames == s.frames and not s3.failed
    ref3 = predict_dataset(net, source, priors, mcfg.img_size, mcfg.n_pts, detections=masks, progress=False,
                           scale_check=True, size_range=sizes, reject_frayed=True)
    for prefix, r in zip(source.prefixes, ref3.results):
        doc = json.loads((tmp_path / "out3" / f"{prefix}_poses.json").read_text())
        for o, sRT in zip(doc["objects"], r["pred_RTs"]):
            np.testing.assert_allclose(o["cam_T_obj"], sRT, atol=2e-6)
    with pytest.raises(UserError, match="eval.. keys only"):
        predict_frames(checked, inp, tmp_path / "out4", masks=str(masks), progress=False,
                       overrides=["model.img_size=32"])
    for f in sorted((tmp_path / "out").rglob("*_poses.json")) + sorted((tmp_path / "out").rglob("*.pkl")):
        assert (tmp_path / "out2" / f.relative_to(tmp_path / "out")).read_bytes() == f.read_bytes(), f


def test_the_runs_detector_and_a_frame_without_detections(run_folder, plain_input, tmp_path):
    from pipelines.predict.user_frames import predict_frames

    cfg, run, _ = run_folder
    source, inp, masks = plain_input
    s = predict_frames(run, inp, tmp_path / "out", min_score=0.99, progress=False)  # the tiny detector: none
    assert s.frames == len(source.prefixes) and not s.failed
    for prefix in source.prefixes:
        assert json.loads((tmp_path / "out" / f"{prefix}_poses.json").read_text())["objects"] == []
    assert s.seconds["detection"] > 0


def _expect_failure(run, inp, out, match, **kw):
    from pipelines.predict.user_frames import predict_frames

    s = predict_frames(run, inp, out, progress=False, **kw)
    assert len(s.failed) == 1 and s.frames == 2, s.failed  # the bad frame fails, the other two go on
    assert re.search(match, s.failed[0][1]), s.failed[0][1]


def test_bad_frames_fail_alone_with_one_line_each(run_folder, plain_input, tmp_path):
    cfg, run, _ = run_folder
    source, inp, masks = plain_input
    first = inp / source.prefixes[0]
    depth = cv2.imread(f"{first}_depth.png", cv2.IMREAD_UNCHANGED)
    cases = [
        ("size", lambda: cv2.imwrite(f"{first}_depth.png", depth[:-10]), r"depth is 320 x 230 but the colour image"),
        ("8bit", lambda: cv2.imwrite(f"{first}_depth.png", (depth // 256).astype(np.uint8)), r"must be 16-bit"),
        ("zero", lambda: cv2.imwrite(f"{first}_depth.png", np.zeros_like(depth)), r"zero everywhere"),
        ("missing", lambda: (inp / f"{source.prefixes[0]}_depth.png").unlink(), r"depth file missing"),
    ]
    for name, spoil, match in cases:
        spoil()
        _expect_failure(run, inp, tmp_path / name, match, masks=str(masks))
        cv2.imwrite(f"{first}_depth.png", depth)


def test_bad_intrinsics_and_run_folders_are_one_clear_error(run_folder, plain_input, tmp_path):
    from pipelines.predict.user_frames import predict_frames

    cfg, run, _ = run_folder
    source, inp, masks = plain_input
    (inp / "intrinsics.json").unlink()
    with pytest.raises(UserError, match="no intrinsics"):
        predict_frames(run, inp, tmp_path / "o", masks=str(masks), progress=False)
    s = predict_frames(run, inp, tmp_path / "o", masks=str(masks), flags=(288.75, 288.75, 500.0, 119.5),
                       progress=False)
    assert s.frames == 0 and len(s.failed) == 3 and "principal point (500.0, 119.5)" in s.failed[0][1]
    bad = tmp_path / "norun"
    bad.mkdir()
    with pytest.raises(UserError, match="not a run folder"):
        predict_frames(bad, inp, tmp_path / "o", flags=(1, 1, 1, 1), progress=False)
    shutil.copy(run / "config.yaml", bad / "config.yaml")
    with pytest.raises(UserError, match="has no pose checkpoint"):
        predict_frames(bad, inp, tmp_path / "o", flags=(1, 1, 1, 1), progress=False)
    import torch

    (bad / "checkpoints").mkdir()
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    state["model_config"]["n_cat"] = 5
    torch.save(state, bad / "checkpoints" / "last.pt")
    with pytest.raises(UserError, match="another architecture|5 categories"):
        predict_frames(bad, inp, tmp_path / "o", flags=(1, 1, 1, 1), progress=False)


def test_cli_prints_the_summary_and_one_line_errors(run_folder, plain_input, tmp_path, capsys):
    from pipelines.cli import main

    cfg, run, _ = run_folder
    source, inp, masks = plain_input
    assert main(["predict", "--run", str(run), "--input", str(inp), "--out", str(tmp_path / "o"),
                 "--masks", str(masks), "--threads", "1", "--pose-workers", "0"]) == 0
    out = capsys.readouterr().out
    assert "frames: 3 done, 0 failed" in out and "| pose stages |" in out
    assert main(["predict", "--run", str(run), "--input", str(inp), "--out", str(tmp_path / "o"),
                 "--threads", "-1"]) == 2
    assert "error: --threads must be >= 0, got -1" in capsys.readouterr().err
    assert main(["predict", "--run", str(run), "--input", str(tmp_path / "nothing"), "--out", str(tmp_path)]) == 2
    assert "error: input not found" in capsys.readouterr().err


def test_one_image_with_its_depth_and_a_depth_scale(run_folder, plain_input, tmp_path):
    """--input one colour image + --depth; depth stored in half-millimetres read back with --depth-scale 0.5."""
    from pipelines.predict.user_frames import predict_frames

    cfg, run, _ = run_folder
    source, inp, masks = plain_input
    first = inp / source.prefixes[0]
    ref = predict_frames(run, inp, tmp_path / "ref", masks=str(masks), progress=False)
    name = source.prefixes[0]
    want = json.loads((tmp_path / "ref" / f"{name}_poses.json").read_text())["objects"]
    depth = cv2.imread(f"{first}_depth.png", cv2.IMREAD_UNCHANGED)
    half = tmp_path / "half_depth.png"
    cv2.imwrite(str(half), (depth.astype(np.uint32) * 2).clip(0, 65535).astype(np.uint16))
    single = tmp_path / "single"
    single.mkdir()
    flat = single / "0000_color.png"
    shutil.copy(f"{first}_color.png", flat)
    shutil.copy(masks / f"results_{name.replace('/', '_')}.pkl", single / "results_0000.pkl")
    intr = json.loads((inp / "intrinsics.json").read_text())
    s = predict_frames(run, flat, tmp_path / "one", depth=str(half), depth_scale=0.5, masks=str(single),
                       flags=(intr["fx"], intr["fy"], intr["cx"], intr["cy"]), progress=False)
    assert s.frames == 1 and not s.failed and ref.frames == 3
    got = json.loads((tmp_path / "one" / "0000_poses.json").read_text())["objects"]
    assert [o["category"] for o in got] == [o["category"] for o in want]
    for a, b in zip(got, want):
        np.testing.assert_allclose(a["cam_T_obj"], b["cam_T_obj"], atol=2e-6)
    with pytest.raises(UserError, match="give its depth with --depth"):
        predict_frames(run, flat, tmp_path / "x", masks=str(single), progress=False)
