"""The depth detector (detector.kind: depth) on the tiny rendered frames (real OSMesa renders): its segments
against the ground-truth masks, training by steps, resume, detections files, COCO AP, pipeline predict, and
a checkpoint of the other kind refused with one line."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import UserError
from pipelines.config import load_pipeline_config
from tests.helpers import DEPTH_DETECTOR, write_config


def _cfg(tiny_world, **detector):
    return load_pipeline_config(write_config(tiny_world, detector=dict(DEPTH_DETECTOR, **detector)))


@pytest.fixture(scope="module")
def depth_run(tiny_world, tmp_path_factory):
    from pipelines.detection.train import train_detector

    cfg = _cfg(tiny_world)
    run = tmp_path_factory.mktemp("depth_det")
    return cfg, run, train_detector(cfg, run, progress=False)


def test_segments_of_rendered_frames_cover_the_objects(tiny_world):
    """Every category instance of the tiny frames with >= 200 visible pixels is one segment (mask IoU >= 0.5)."""
    from datagen.nocs_io import read_depth
    from pipelines.data.frames import open_source
    from pipelines.detection.data import frame_instances
    from pipelines.detection.segments import depth_segments

    cfg = _cfg(tiny_world)
    found = total = 0
    for split in ("train", "val"):
        source = open_source(cfg.dataset_root, split)
        for prefix in source.prefixes:
            base = str(source.root / prefix)
            seg = depth_segments(read_depth(base + "_depth.png").astype(np.float32) / 1000.0, source.K,
                                 cfg.detector.segments, np.random.default_rng(0))
            assert seg.plane is not None  # the table or the floor
            for m in frame_instances(base).masks:
                if m.sum() < 200:
                    continue
                total += 1
                found += bool(len(seg.masks)) and max((s & m).sum() / (s | m).sum() for s in seg.masks) >= 0.5
    assert total >= 20 and found / total >= 0.9, (found, total)


def test_sensor_copies_add_the_samples_of_each_frames_noisy_depth(tiny_world):
    import dataclasses

    from pipelines.data.sources import train_sources
    from pipelines.detection.depth_detector import collect

    cfg = _cfg(tiny_world, sensor=1.0)
    sources = train_sources(cfg)
    plain = collect(sources, dataclasses.replace(cfg.detector, sensor=0.0), progress=False, noise=cfg.data.noise)
    both = collect(sources, cfg.detector, progress=False, noise=cfg.data.noise)
    again = collect(sources, cfg.detector, progress=False, noise=cfg.data.noise)
    np.testing.assert_array_equal(both.images, again.images)  # the sensor's draw is keyed, not global
    n_gt = lambda d: int((d.labels > 0).sum())  # noqa: E731
    # each frame's instances again (64 px or more); the noisy depth cuts a few more fragments off, whose unions with
    # their object also match it
    assert 1.6 * n_gt(plain) <= n_gt(both) <= 2.25 * n_gt(plain)
    assert len(both.labels) > 1.5 * len(plain.labels)
    seen = {x.tobytes() for x in plain.images}
    new = [x for x in both.images if x.tobytes() not in seen]  # the crops of the noisy depth
    assert len(new) >= 0.8 * len(plain.labels)


def test_trains_by_steps_and_writes_detections_and_coco_ap(depth_run, tmp_path):
    from pipelines.data.frames import detections_path, read_detections
    from pipelines.run import _eval_source, run_detector

    cfg, run, res = depth_run
    assert res.epochs == 2 and not res.stopped_by_budget
    log = (run / "detector_log.csv").read_text().splitlines()
    assert len(log) == 3 and log[0].startswith("epoch,loss,accuracy") and all(r.split(",")[4] == "3" for r in log[1:])
    source = _eval_source(cfg)
    coco = run_detector(cfg, res.checkpoint, source, tmp_path / "det", progress=False)
    assert coco["frames"] == len(source.prefixes) and coco["detector"].startswith("depth segments")
    for prefix in source.prefixes:
        det = read_detections(detections_path(tmp_path / "det", prefix))
        n = len(det["class_ids"])
        assert det["masks"].shape == (240, 320, n) and det["rois"].shape == (n, 4)
        assert np.all((det["class_ids"] >= 1) & (det["class_ids"] <= 6)) and np.all(det["scores"] >= 0.05)


def test_a_run_interrupted_after_an_epoch_resumes_to_the_same_classifier(depth_run, tmp_path, monkeypatch):
    import torch

    from pipelines.detection.train import train_detector

    cfg, run, res = depth_run
    real_step, calls = torch.optim.AdamW.step, []

    def step_then_stop(self, *a, **k):
        calls.append(1)
        if len(calls) > cfg.detector.iters_per_epoch:  # the first step of epoch 2: after epoch 1's checkpoint
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    monkeypatch.setattr(torch.optim.AdamW, "step", step_then_stop)
    with pytest.raises(KeyboardInterrupt):
        train_detector(cfg, tmp_path, progress=False)
    monkeypatch.setattr(torch.optim.AdamW, "step", real_step)
    assert train_detector(cfg, tmp_path, resume=True, progress=False).epochs == 2
    assert len((tmp_path / "detector_log.csv").read_text().splitlines()) == 3
    a = torch.load(res.checkpoint, weights_only=False)["model"]
    b = torch.load(tmp_path / "checkpoints" / "detector_last.pt", weights_only=False)["model"]
    for k in a:  # samples, permutations, augmentation and dropout are seeded as in one run
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)


def test_a_checkpoint_of_the_other_kind_is_one_clear_error(depth_run, tiny_world):
    from pipelines.detection.train import load_detector, open_detector

    cfg, run, res = depth_run
    maskrcnn = load_pipeline_config(write_config(tiny_world))
    with pytest.raises(UserError, match=r"detector.kind = 'depth', the config asks for 'maskrcnn'"):
        open_detector(res.checkpoint, expect=maskrcnn.detector)
    with pytest.raises(UserError, match="not a Mask R-CNN"):
        load_detector(res.checkpoint)
    with pytest.raises(UserError, match="detector.classifier_width"):
        open_detector(res.checkpoint, expect=_cfg(tiny_world, classifier_width=16).detector)


def test_predict_finds_objects_with_the_depth_detector(depth_run, tiny_world, tmp_path):
    """pipeline predict on plain RGB-D frames with a run folder whose detector is the depth one."""
    import json
    import shutil

    from common.configtools import save_config
    from pipelines.data.frames import open_source
    from pipelines.data.prepare import ensure_priors
    from pipelines.predict.user_frames import predict_frames
    from pipelines.training.loop import train

    cfg, det_run, _ = depth_run
    cfg = load_pipeline_config(write_config(tiny_world, detector=DEPTH_DETECTOR, model={"img_size": 32, "n_pts": 64},
                                            train={"epochs": 1, "iters_per_epoch": 1, "batch_size": 2,
                                                   "val_frames": 0}))
    run = tmp_path / "run"
    priors, _ = ensure_priors(cfg)
    train(cfg, run, priors, progress=False)
    shutil.copy(det_run / "checkpoints" / "detector_last.pt", run / "checkpoints" / "detector_last.pt")
    save_config(cfg, run / "config.yaml")
    np.save(run / "priors.npy", priors)
    source = open_source(cfg.dataset_root, "val")
    inp = tmp_path / "in"
    for prefix in source.prefixes:
        (inp / prefix).parent.mkdir(parents=True, exist_ok=True)
        for suffix in ("color.png", "depth.png"):
            shutil.copy(f"{source.root / prefix}_{suffix}", f"{inp / prefix}_{suffix}")
    shutil.copy(source.root / "intrinsics.json", inp / "intrinsics.json")
    s = predict_frames(run, inp, tmp_path / "out", progress=False)
    assert s.frames == len(source.prefixes) and not s.failed
    objects = [json.loads((tmp_path / "out" / f"{p}_poses.json").read_text())["objects"] for p in source.prefixes]
    assert sum(len(o) for o in objects) > 0  # min_score 0: every segment's best class reaches the poses


def test_depth_detector_config_errors_name_the_key(tiny_world):
    for bad, key in (({"segments": {"min_height": 0.7}}, "min_height"), ({"segments": {"edge_abs": 0}}, "edge_abs"),
                     ({"crop": 8}, "detector.crop"), ({"warmup_fraction": 1.0}, "warmup_fraction"),
                     ({"segments": {"bogus": 1}}, "bogus"), ({"batch_size": 1}, "batch_size")):
        with pytest.raises(UserError, match=key):
            _cfg(tiny_world, **bad)
