"""The detection stage on the tiny rendered frames: training, resume, detections files, COCO AP,
ground truth given as detections, and the bad inputs (each one clear line, nothing half-written)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from common.errors import UserError
from pipelines.config import load_pipeline_config
from pipelines.data.prepare import ensure_priors
from tests.helpers import TINY, gt_detections_of, write_config


@pytest.fixture(scope="module")
def trained(tiny_world, tmp_path_factory):
    """The tiny config's detector trained for its few steps, in a run folder of its own."""
    from pipelines.detection.train import train_detector

    cfg = load_pipeline_config(write_config(tiny_world))
    run = tmp_path_factory.mktemp("det_run")
    res = train_detector(cfg, run, progress=False)
    return cfg, run, res


def test_detector_trains_and_writes_detections_the_reader_accepts(trained, tmp_path):
    from pipelines.data.frames import detections_path, read_detections
    from pipelines.run import _eval_source, run_detector

    cfg, run, res = trained
    assert res.checkpoint.is_file() and res.epochs == cfg.detector.epochs
    log = (run / "detector_log.csv").read_text().splitlines()
    assert len(log) == 1 + cfg.detector.epochs and log[0].startswith("epoch,loss,loss_classifier")
    source = _eval_source(cfg)
    coco = run_detector(cfg, res.checkpoint, source, tmp_path / "det", progress=False)
    for prefix in source.prefixes:
        det = read_detections(detections_path(tmp_path / "det", prefix))
        n = len(det["class_ids"])
        assert det["masks"].shape[:2] == (240, 320) and det["masks"].shape[2] == n and det["masks"].dtype == bool
        assert det["rois"].shape == (n, 4) and det["scores"].shape == (n,)
        assert np.all((det["class_ids"] >= 1) & (det["class_ids"] <= 6))
        for k in range(n):  # each mask inside its roi [y1, x1, y2, x2] (rounded outwards)
            rows, cols = np.nonzero(det["masks"][:, :, k])
            y1, x1, y2, x2 = det["rois"][k]
            assert not len(rows) or (rows.min() >= y1 - 1 and rows.max() < y2 + 1 and cols.min() >= x1 - 1
                                     and cols.max() < x2 + 1)
    assert set(coco) >= {"bbox", "segm", "frames"} and coco["frames"] == len(source.prefixes)
    for kind in ("bbox", "segm"):
        assert 0.0 <= coco[kind]["AP50"] <= 1.0
    assert (tmp_path / "det" / "coco_metrics.json").is_file()


def test_ground_truth_as_detections_scores_like_ground_truth_masks(tiny_world, tmp_path):
    """GT masks, classes and score 1 given as detections: the same poses and metrics as the GT-mask mode,
    and COCO box and mask AP 1.0."""
    from model.registry import build_model
    from pipelines.data.frames import detections_path
    from pipelines.detection.coco import coco_metrics
    from pipelines.detection.data import frame_instances
    from pipelines.detection.infer import FrameDetections
    from pipelines.evaluation.predictions import predict_dataset
    from pipelines.evaluation.protocol import evaluate
    from pipelines.run import _eval_source

    cfg = load_pipeline_config(write_config(tiny_world))
    priors, _ = ensure_priors(cfg)
    source = _eval_source(cfg)
    det_dir = tmp_path / "gt_det"
    det_dir.mkdir()
    frames = []
    for prefix in source.prefixes:
        det = gt_detections_of(source, prefix)
        detections_path(det_dir, prefix).write_bytes(pickle.dumps(det, protocol=2))
        inst = frame_instances(str(source.root / prefix))
        boxes = det["rois"][:, [1, 0, 3, 2]].astype(np.float64)
        frames.append(FrameDetections(prefix, boxes, inst.class_ids, np.ones(len(inst.ids)), inst.masks))
    net = build_model(cfg.model, seed=0).eval()
    kw = dict(img_size=cfg.model.img_size, n_pts=cfg.model.n_pts, progress=False)
    a = predict_dataset(net, source, priors, **kw)
    b = predict_dataset(net, source, priors, detections=det_dir, **kw)
    assert a.instances == b.instances > 0
    for ra, rb in zip(a.results, b.results):
        for key in ("pred_class_ids", "pred_bboxes", "pred_scores", "pred_RTs", "pred_scales"):
            np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
    ma, mb = evaluate(a.results), evaluate(b.results)
    for formula in ma:
        assert ma[formula].summary() == mb[formula].summary()
    coco = coco_metrics([frame_instances(str(source.root / p)) for p in source.prefixes], frames)
    for kind in ("bbox", "segm"):
        assert coco[kind]["AP"] == pytest.approx(1.0) and coco[kind]["AP50"] == pytest.approx(1.0)


def test_detector_resume_continues_where_it_stopped(tiny_world, tmp_path):
    from pipelines.detection.train import checkpoint_path, train_detector

    full = load_pipeline_config(write_config(tiny_world))
    half = load_pipeline_config(write_config(tiny_world, detector=dict(TINY["detector"], epochs=1)))
    a, b = tmp_path / "a", tmp_path / "b"
    train_detector(full, a, progress=False)
    assert train_detector(half, b, progress=False).epochs == 1
    res = train_detector(full, b, resume=True, progress=False)
    assert res.epochs == 2
    sa = torch.load(checkpoint_path(a), weights_only=False)
    sb = torch.load(checkpoint_path(b), weights_only=False)
    assert sa["step"] == sb["step"] == 2 * full.detector.iters_per_epoch
    for k, v in sa["model"].items():
        torch.testing.assert_close(sb["model"][k], v, rtol=1e-5, atol=1e-6, msg=k)
    assert len((b / "detector_log.csv").read_text().splitlines()) == 3


def test_detector_checkpoint_of_another_backbone_or_class_count_is_one_clear_error(trained, tiny_world, tmp_path):
    from pipelines.detection.train import load_detector

    cfg, run, res = trained
    other = load_pipeline_config(write_config(tiny_world, detector=dict(TINY["detector"], backbone="resnet34")))
    with pytest.raises(UserError, match="detector.backbone = 'resnet18', the config asks for 'resnet34'"):
        load_detector(res.checkpoint, expect=other.detector)
    state = torch.load(res.checkpoint, weights_only=False)
    state["num_classes"] = 81
    bad = tmp_path / "bad.pt"
    torch.save(state, bad)
    with pytest.raises(UserError, match="81 classes"):
        load_detector(bad)
    with pytest.raises(UserError, match="not a detector checkpoint"):
        torch.save({"model_config": {}, "model": {}}, bad)
        load_detector(bad)


def test_bad_detections_are_one_clear_error_and_nothing_is_written(trained, tiny_world, tmp_path):
    from pipelines.data.frames import detections_path
    from pipelines.run import _eval_source, evaluate_run

    cfg, run, res = trained
    source = _eval_source(cfg)
    det_dir = tmp_path / "det"
    det_dir.mkdir()
    for prefix in source.prefixes[1:]:  # the first frame lacks its file
        detections_path(det_dir, prefix).write_bytes(pickle.dumps(gt_detections_of(source, prefix), protocol=2))
    ext = load_pipeline_config(write_config(tiny_world, detector=None,
                                            eval=dict(TINY["eval"], masks="detections", detections=str(det_dir))))
    priors, _ = ensure_priors(ext)
    out = tmp_path / "run"
    with pytest.raises(UserError, match=r"lacks 1 of 3 frames .* first results_val_00000_0000.pkl"):
        evaluate_run(ext, out, priors, "", {}, checkpoint=tmp_path / "pose.pt")  # checked before the model loads
    assert not (out / "results").exists() and not (out / "metrics.json").exists()
    det = gt_detections_of(source, source.prefixes[0])
    del det["scores"]
    detections_path(det_dir, source.prefixes[0]).write_bytes(pickle.dumps(det, protocol=2))
    from model.registry import build_model
    from pipelines.evaluation.predictions import predict_dataset

    with pytest.raises(UserError, match="has no key 'scores'"):
        predict_dataset(build_model(ext.model, seed=0), source, priors, ext.model.img_size, ext.model.n_pts,
                        detections=det_dir, progress=False)


def test_frames_without_masks_and_an_empty_train_split_are_one_clear_error(tiny_world, tmp_path):
    import shutil

    from pipelines.detection.train import train_detector

    cfg = load_pipeline_config(write_config(tiny_world))
    frames = tmp_path / "frames"
    shutil.copytree(cfg.dataset_root, frames)
    (frames / "train" / "00000" / "0003_mask.png").unlink()
    broken = load_pipeline_config(write_config(tiny_world, dataset=str(frames)))
    with pytest.raises(UserError, match=r"1 of 12 frames .* lack files, first .*0003_mask.png"):
        train_detector(broken, tmp_path / "r1", progress=False)
    (frames / "train_list.txt").write_text("")
    with pytest.raises(UserError, match="frame list is empty"):
        train_detector(broken, tmp_path / "r2", progress=False)
    assert not (tmp_path / "r1" / "checkpoints" / "detector_last.pt").exists()


def test_detector_config_errors_name_the_key(tmp_path):
    import yaml

    for change, match in (({"backbone": "vgg"}, "detector.backbone' must be one of"),
                          ({"colour": 1}, "unknown key 'detector.colour'"),
                          ({"min_score": 1.5}, "detector.min_score must be in")):
        raw = dict(TINY, detector=dict(TINY["detector"], **change))
        path = tmp_path / "c.yaml"
        path.write_text(yaml.safe_dump(raw))
        with pytest.raises(UserError, match=match):
            load_pipeline_config(path)


def test_a_weights_file_starts_the_detector_and_a_foreign_file_is_refused(tiny_world, tmp_path):
    """detector.weights: a Mask R-CNN state dict (its class heads may differ), an ImageNet ResNet, or an error."""
    import dataclasses

    import torchvision

    from pipelines.detection.model import build_detector

    cfg = load_pipeline_config(write_config(tiny_world))
    torch.manual_seed(1)
    ref = build_detector(dataclasses.replace(cfg.detector, norm="frozen_batch"))
    full = tmp_path / "maskrcnn.pt"
    torch.save(ref.state_dict(), full)
    net = build_detector(dataclasses.replace(cfg.detector, weights=str(full)))
    for k, v in ref.state_dict().items():
        torch.testing.assert_close(net.state_dict()[k], v, msg=k)
    resnet = tmp_path / "resnet18.pt"
    r18 = torchvision.models.resnet18(weights=None)
    torch.save(r18.state_dict(), resnet)
    net = build_detector(dataclasses.replace(cfg.detector, weights=str(resnet)))
    torch.testing.assert_close(net.backbone.body.conv1.weight, r18.conv1.weight)
    bad = tmp_path / "bad.pt"
    torch.save({"foo": torch.zeros(3)}, bad)
    with pytest.raises(UserError, match="neither a torchvision Mask R-CNN nor a ResNet"):
        build_detector(dataclasses.replace(cfg.detector, weights=str(bad)))
    with pytest.raises(UserError, match="file not found"):
        build_detector(dataclasses.replace(cfg.detector, weights=str(tmp_path / "none.pt")))
    r34 = tmp_path / "resnet34.pt"
    torch.save(torchvision.models.resnet34(weights=None).state_dict(), r34)
    with pytest.raises(UserError, match="does not fit detector.backbone"):
        build_detector(dataclasses.replace(cfg.detector, weights=str(r34)))


def test_detect_cli_writes_the_files_and_prints_coco_ap(trained, tiny_world, tmp_path, capsys):
    from pipelines.cli import main

    cfg, run, res = trained
    out = tmp_path / "det"
    path = write_config(tiny_world)
    assert main(["detect", "--config", str(path), "--checkpoint", str(res.checkpoint), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 detections files" in text and "COCO mask AP" in text
    assert main(["detect", "--config", str(path), "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err


def test_frame_detections_in_spds_layout(tiny_world):
    """FrameDetections (x1, y1, x2, y2 boxes, (N, H, W) masks) -> SPD's rois [y1, x1, y2, x2], masks (H, W, N),
    filtered by score: the ground truth's own boxes come back as its rois."""
    from pipelines.data.frames import open_source
    from pipelines.detection.data import frame_instances, masks_to_boxes
    from pipelines.detection.infer import FrameDetections

    cfg = load_pipeline_config(write_config(tiny_world))
    source = open_source(cfg.dataset_root, "val")
    prefix = source.prefixes[0]
    inst = frame_instances(str(source.root / prefix))
    scores = np.linspace(0.9, 0.1, len(inst.ids))
    det = FrameDetections(prefix, masks_to_boxes(inst.masks).astype(np.float64), inst.class_ids, scores, inst.masks)
    spd = det.spd(0.5)
    want = gt_detections_of(source, prefix)
    keep = scores >= 0.5
    assert 0 < keep.sum() < len(scores)
    np.testing.assert_array_equal(spd["rois"], want["rois"][keep])
    np.testing.assert_array_equal(spd["class_ids"], want["class_ids"][keep])
    np.testing.assert_array_equal(spd["masks"], want["masks"][:, :, keep])
    assert spd["masks"].shape[:2] == inst.masks.shape[1:]
