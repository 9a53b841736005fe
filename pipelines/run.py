"""`pipeline run train-eval`: meshes -> priors -> frames -> training -> [detector -> detections] ->
poses -> metrics -> report.

Each stage skips itself when its outputs are present and complete: mesh instances and frames
are checked one by one (datagen resumes them), the priors file exists, training (of the pose
network, then of the detector when the config has a ``detector:`` section) resumes from its last
checkpoint and is done when ``train_done.json`` / ``detector_done.json`` match the config.
Detection and evaluation (minutes at most) always run again, so the report always shows the
last checkpoints. A second run of the same command therefore only does what the first did not finish.

With a detector, poses are scored twice: with ground-truth masks, and on the detector's masks,
classes and scores (the paper's protocol, as NOCS, SPD and 6D-ViT report).

Run folder ``runs/<name>/`` (or ``--out``): ``config.yaml`` (resolved), ``checkpoints/last.pt``,
``train_log.csv``, ``results/*.pkl`` (NOCS layout, ground-truth masks), ``metrics.json``,
``report.md``, ``ap_iou.png``, ``ap_rotation.png``, ``ap_translation.png``, ``boxes_*.png``; with a
detector also ``checkpoints/detector_last.pt``, ``detector_log.csv``, ``detections/`` (SPD-layout
detections of the eval split and ``coco_metrics.json``), ``results_detections/*.pkl``,
``detections_*.png`` (detected masks).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from common.configtools import config_hash, save_config, to_dict
from common.errors import UserError
from common.fileio import atomic_write, atomic_write_text, ensure_dir
from common.locks import FolderLock
from datagen.dataset_config import content_dict
from pipelines.config import PipelineConfig, load_pipeline_config
from pipelines.console import stage
from pipelines.data.prepare import ensure_dataset, ensure_meshes, ensure_priors


def _eval_source(cfg: PipelineConfig):
    from pipelines.data.sources import resolve_source

    return resolve_source(cfg.eval.source, cfg)


def make_validator(cfg: PipelineConfig, priors: np.ndarray):
    """Quick validation: 5°5cm, 10°5cm and 3D50 on the first ``train.val_frames`` eval frames."""
    from pipelines.evaluation.predictions import predict_dataset
    from pipelines.evaluation.protocol import evaluate

    source = _eval_source(cfg)

    def validate(net, epoch: int, size_range: np.ndarray | None = None) -> dict:
        sizes = size_range if cfg.eval.size_range else None
        s = predict_dataset(net, source, priors, cfg.model.img_size, cfg.model.n_pts,
                            max_frames=cfg.train.val_frames, batch_size=cfg.eval.batch_size, seed=cfg.eval.seed,
                            progress=False, scale_check=cfg.eval.scale_check, size_range=sizes,
                            refine=cfg.eval.refine, spans=cfg.eval.refine_span_deg.as_tuple(cfg.categories.names),
                            support=cfg.eval.refine_support, reject_frayed=cfg.eval.reject_frayed)
        net.train()
        if not s.results:
            return {}
        m = evaluate(s.results, formulas=("published",), categories=cfg.categories)["published"].summary()
        return {"5deg5cm": m["5deg5cm"], "10deg5cm": m["10deg5cm"], "3D50": m["3D50"]}

    return validate


def run_train_eval(config: str | Path, out: str | Path | None = None, workers: int = 2, progress: bool = True,
                   overrides: tuple[str, ...] | list[str] = ()) -> Path:
    cfg = load_pipeline_config(config, overrides)
    run_dir = ensure_dir(out or Path("runs") / cfg.name)
    with FolderLock(run_dir, "run folder"):  # one writer: a second run into this folder stops at once
        return _train_eval(cfg, run_dir, workers, progress)


def _train_eval(cfg: PipelineConfig, run_dir: Path, workers: int, progress: bool) -> Path:
    save_config(cfg, run_dir / "config.yaml")
    t_all = time.perf_counter()

    stage(f"meshes: {cfg.data.meshes}")
    ensure_meshes(cfg)
    priors, priors_how = ensure_priors(cfg)
    # the run folder keeps its priors: `pipeline predict --run` needs no mesh library
    atomic_write(run_dir / "priors.npy", lambda p: np.save(p, priors))
    if not cfg.train.sources or not cfg.eval.source.root:
        stage(f"frames: rendering {cfg.dataset_root} (complete frames are skipped)")
        ensure_dataset(cfg, workers)

    done_path = run_dir / "train_done.json"
    chash = config_hash(to_dict(cfg.model) | {"train": _train_dict(cfg), "data": content_dict(cfg.data)})
    done = json.loads(done_path.read_text()) if done_path.is_file() else {}
    last = run_dir / "checkpoints" / "last.pt"
    if done.get("config_hash") == chash and done.get("complete", True) and last.is_file():
        stage("train: complete, skipped")
    else:
        from pipelines.training.loop import train

        done = _begin(done_path, done, chash, last, "train")
        stage(f"train: {cfg.model.rgb} + {cfg.model.point} ({cfg.model.variant}), {cfg.train.epochs} epochs, "
              f"precision {cfg.train.precision}")
        t0 = time.perf_counter()
        res = train(cfg, run_dir, priors, resume=True, validate=make_validator(cfg, priors), progress=progress)
        minutes = done.get("minutes", 0.0) + (time.perf_counter() - t0) / 60
        # a checkpoint trained elsewhere (torchrun): this call found it finished; its epochs' time is the record
        from pipelines.checkpoints import history_minutes, read_checkpoint

        epochs_min = history_minutes(read_checkpoint(res.checkpoint)["history"])
        done = {"config_hash": chash, "complete": True, "epochs": res.epochs,
                "stopped_by_budget": res.stopped_by_budget, "minutes": max(minutes, epochs_min)}
        atomic_write_text(done_path, json.dumps(done, indent=1) + "\n")

    if cfg.detector is not None:
        ensure_detector(cfg, run_dir, progress)
        stage(f"detect: {cfg.eval.split} split into {run_dir / 'detections'}")
        run_detector(cfg, run_dir / "checkpoints" / "detector_last.pt", _eval_source(cfg), run_dir / "detections",
                     max_frames=cfg.eval.max_frames or None, progress=progress)

    evaluate_run(cfg, run_dir, priors, priors_how, done, progress=progress)
    stage(f"done in {(time.perf_counter() - t_all) / 60:.1f} min: {run_dir / 'report.md'}")
    return run_dir


def _begin(done_path: Path, done: dict, chash: str, checkpoint: Path, what: str) -> dict:
    """Before a training of config ``chash`` starts or resumes: a checkpoint that another config trained to the
    end (``done`` says so) is not resumed but kept beside, as ``<name>-<its hash>.pt``; the done file then names
    this config, not complete, so that an interruption resumes this training and no other. Returns it."""
    if done and done.get("config_hash") != chash and checkpoint.is_file():
        kept = checkpoint.with_name(f"{checkpoint.stem}-{str(done.get('config_hash'))[:8]}{checkpoint.suffix}")
        os.replace(checkpoint, kept)
        stage(f"{what}: {checkpoint} was trained with another config; kept as {kept.name}, training anew")
    if done.get("config_hash") != chash or done.get("complete", True):
        done = {"config_hash": chash, "complete": False}
        atomic_write_text(done_path, json.dumps(done, indent=1) + "\n")
    return done


def _train_dict(cfg: PipelineConfig) -> dict:
    """The train section as its hash sees it: without the sensor's looks where they are off (the hash a run
    made before they existed has)."""
    out = to_dict(cfg.train)
    if cfg.train.sensor.depth == 0 and cfg.train.sensor.colour == 0:
        out.pop("sensor")
    if cfg.train.backdrop == 0:
        out.pop("backdrop")
    return out


def ensure_detector(cfg: PipelineConfig, run_dir: Path, progress: bool = True) -> dict:
    """Trains the detector unless ``detector_done.json`` matches the config; returns its facts."""
    from pipelines.detection.train import checkpoint_path, train_detector

    done_path = run_dir / "detector_done.json"
    # what training depends on: not the keys that only filter its detections
    trained = {k: v for k, v in to_dict(cfg.detector).items() if k not in ("min_score", "max_detections")}
    chash = config_hash({"detector": trained, "data": content_dict(cfg.data),
                         "sources": [to_dict(s) for s in cfg.train.sources]})
    done = json.loads(done_path.read_text()) if done_path.is_file() else {}
    if done.get("config_hash") == chash and done.get("complete", True) and checkpoint_path(run_dir).is_file():
        stage("detector: complete, skipped")
        return done
    done = _begin(done_path, done, chash, checkpoint_path(run_dir), "detector")
    d = cfg.detector
    what = f"Mask R-CNN {d.backbone}-FPN at {d.width} x {d.height}" if d.kind == "maskrcnn" else \
        f"depth segments + RGB-D crop classifier ({d.crop} px)"
    stage(f"detector: {what}, " + (f"{d.time_budget_min:g} min budget" if d.time_budget_min else f"{d.epochs} epochs"))
    t0 = time.perf_counter()
    res = train_detector(cfg, run_dir, resume=True, progress=progress)
    done = {"config_hash": chash, "complete": True, "epochs": res.epochs, "stopped_by_budget": res.stopped_by_budget,
            "minutes": done.get("minutes", 0.0) + (time.perf_counter() - t0) / 60}
    atomic_write_text(done_path, json.dumps(done, indent=1) + "\n")
    return done


def run_detector(cfg: PipelineConfig, checkpoint: Path, source, out: Path, max_frames: int | None = None,
                 progress: bool = True) -> dict | None:
    """Detections of ``source`` into ``out`` (SPD layout) and, where its frames have masks, COCO AP in
    ``out/coco_metrics.json``; returns those metrics (None without ground truth)."""
    from pipelines.checkpoints import history_minutes
    from pipelines.detection.coco import coco_metrics
    from pipelines.detection.data import FRAME_FILES, frame_instances
    from pipelines.detection.infer import detect_source
    from pipelines.detection.train import open_detector
    from pipelines.device import resolve_device

    out = Path(out)
    # the architecture must match the config; thresholds, precision and device are the config's
    det, state = open_detector(checkpoint, expect=cfg.detector, thresholds=cfg.detector, categories=cfg.categories)
    dc = det.dc
    det = det.to(resolve_device(dc.device))
    # a fresh folder swapped in when complete: never a mix of two checkpoints' detections
    tmp = out.with_name("." + out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    s = detect_source(det, source, tmp, max_frames=max_frames, progress=progress)
    have_gt = bool(s.frames) and all(Path(f"{f.prefix}_{x}").is_file() for f in s.frames for x in FRAME_FILES)
    n = len(cfg.categories)
    metrics = coco_metrics([frame_instances(f.prefix, n) for f in s.frames], s.frames, cfg.categories.names) \
        if have_gt else None
    if metrics is not None:
        metrics.update(frames=len(s.frames), seconds=round(s.seconds, 1),
                       frames_per_s=round(len(s.frames) / s.seconds, 2), min_score=dc.min_score,
                       detector=det.name,
                       train_epochs=len(state.get("history", [])),
                       train_minutes=round(history_minutes(state.get("history", [])), 2),
                       train_images=int(sum(h.get("steps", 0) for h in state.get("history", [])) * dc.batch_size),
                       train_unit="images" if dc.kind == "maskrcnn" else "crops")
        atomic_write_text(tmp / "coco_metrics.json", json.dumps(metrics, indent=1) + "\n")
    _swap_in(ensure_dir(tmp), out)
    return metrics


def _predict_partial(res_dir: Path, **kwargs):
    """Runs predict_dataset into a fresh ``.<name>.partial`` folder beside ``res_dir``; returns (summary, folder)."""
    from pipelines.evaluation.predictions import predict_dataset

    tmp = res_dir.with_name("." + res_dir.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    s = predict_dataset(results_dir=tmp, **kwargs)
    return s, ensure_dir(tmp)


def _swap_in(tmp: Path, res_dir: Path) -> None:
    shutil.rmtree(res_dir, ignore_errors=True)
    os.replace(tmp, res_dir)


def _size_range(cfg: PipelineConfig, state: dict, ckpt: Path) -> tuple[np.ndarray | None, str]:
    """The category sizes the scale check keeps to, and where they come from: none where ``eval.size_range``
    is false, else the checkpoint's, else (a checkpoint from before they were stored) the config's training
    labels, else none."""
    from pipelines.data.size_prior import checkpoint_size_range, training_size_range
    from pipelines.data.sources import train_sources

    if not cfg.eval.size_range:
        return None, "no size range: eval.size_range is false"
    r = checkpoint_size_range(state, f"checkpoint {ckpt}", len(cfg.categories))
    if r is not None:
        return r, "within the checkpoint's training sizes"
    try:
        return training_size_range(train_sources(cfg)), "within the sizes of the config's training labels"
    except UserError:
        return None, "no size range: the checkpoint has none and the training labels are not here"


def evaluate_run(cfg: PipelineConfig, run_dir: Path, priors: np.ndarray, priors_how: str, train_facts: dict,
                 checkpoint: Path | None = None, progress: bool = True) -> dict:
    """Predictions -> results pickles -> metrics.json -> report.md, plots and box images.

    Poses are scored with ground-truth masks, and also on detections: the run's own
    (``<run>/detections``, when the config has a detector) or ``eval.detections`` (eval.masks:
    detections).
    """
    from datagen.nocs_io import read_color
    from model.registry import count_parameters
    from pipelines.checkpoints import history_minutes, load_model
    from pipelines.device import resolve_device
    from pipelines.evaluation.drawing import draw_detections, draw_results
    from pipelines.evaluation.error_split import as_json, error_split
    from pipelines.evaluation.protocol import evaluate, metrics_json
    from pipelines.evaluation.report import plot_curves, write_metrics, write_report_md
    from pipelines.evaluation.results import load_results

    source = _eval_source(cfg)
    n_frames = len(source.prefixes) if not cfg.eval.max_frames else min(cfg.eval.max_frames, len(source.prefixes))
    det_dir = run_dir / "detections" if cfg.detector is not None else \
        (Path(cfg.eval.detections) if cfg.eval.masks == "detections" else None)
    if det_dir is not None:
        from pipelines.detection.infer import check_detections_folder

        check_detections_folder(det_dir, source, n_frames)  # before anything is written
    ckpt = checkpoint or run_dir / "checkpoints" / "last.pt"
    net, mcfg, state = load_model(ckpt)
    from pipelines.checkpoints import check_priors, checkpoint_categories

    cfg.categories.check_same(checkpoint_categories(state, ckpt), f"checkpoint {ckpt}")
    check_priors(state, priors, f"checkpoint {ckpt}")
    device = resolve_device(cfg.train.device)
    net = net.to(device)
    size_range, sizes_from = _size_range(cfg, state, ckpt) if cfg.eval.scale_check else (None, "")
    common = dict(net=net, source=source, priors=priors, img_size=mcfg.img_size, n_pts=mcfg.n_pts,
                  max_frames=n_frames, batch_size=cfg.eval.batch_size, seed=cfg.eval.seed, progress=progress,
                  scale_check=cfg.eval.scale_check, size_range=size_range, refine=cfg.eval.refine,
                  spans=cfg.eval.refine_span_deg.as_tuple(cfg.categories.names), pose_workers=cfg.eval.pose_workers,
                  threads=cfg.eval.threads, support=cfg.eval.refine_support, reject_frayed=cfg.eval.reject_frayed)
    check = f", scales checked against depth ({sizes_from})" if cfg.eval.scale_check else ""
    check += ", poses refined against depth" if cfg.eval.refine else ""
    check += " and its support" if cfg.eval.refine and cfg.eval.refine_support else ""
    check += ", frayed mask edges left out" if cfg.eval.reject_frayed else ""
    stage(f"eval: {n_frames} frames of {source.name}, ground-truth masks{check}")
    s, gt_tmp = _predict_partial(run_dir / "results", **common)
    if not s.results:
        raise UserError(f"no evaluation frame could be read from {source.root}")
    results = load_results(gt_tmp)
    metrics = evaluate(results, formulas=("published", "corrected"), categories=cfg.categories)
    summary = metrics_json(metrics) | {"errors": as_json(error_split(results, cfg.categories))}
    if s.unrefined:
        summary["unrefined"] = _unrefined_json(s.unrefined, cfg)
    hist = state.get("history", [])
    run = {
        "name": cfg.name, "model": f"{mcfg.rgb} + {mcfg.point} ({mcfg.variant})",
        "parameters": count_parameters(net).total, "img_size": mcfg.img_size, "n_pts": mcfg.n_pts,
        "train_data": ", ".join(f"{x.kind}:{x.split} x{x.weight}" for x in cfg.train.sources)
        or f"{cfg.dataset_root} train split ({cfg.data.splits['train'].frames} frames of the library's train "
           f"instances, {cfg.meshes.train} per category)",
        "eval_data": f"{source.name} at {source.root} ({cfg.meshes.val} unseen instances per category)"
        if source.name.startswith("synthetic") else f"{source.name} at {source.root}",
        "epochs": len(hist), "train_steps": int(sum(h.get("steps", 0) for h in hist)),
        "batch_size": cfg.train.batch_size,
        # a folder of ``pipeline train`` alone has no train_done.json: then the epochs' own times
        "train_minutes": float(train_facts.get("minutes", history_minutes(hist))),
        "stopped_by_budget": bool(train_facts.get("stopped_by_budget", False)),
        "device": torch.cuda.get_device_name(device) if device.type == "cuda"
        else f"CPU ({platform.machine()}, {torch.get_num_threads()} threads)",
        "eval_instances": s.instances, "pose_failures": s.pose_failures, "eval_seconds": round(s.seconds, 1),
        "scale_check": cfg.eval.scale_check, "size_range": sizes_from,
        "scales_corrected": s.scales_corrected, "refine": cfg.eval.refine,
        "refine_span_deg": cfg.eval.refine_span_deg.as_dict() if cfg.eval.refine else {},
        "refine_support": cfg.eval.refine and cfg.eval.refine_support, "reject_frayed": cfg.eval.reject_frayed,
        "poses_turned": s.poses_turned,
        "skipped_frames": s.skipped_frames, "priors": priors_how, "config": str(run_dir / "config.yaml"),
    }
    extra = {}
    det_results = det_tmp = None
    if det_dir is not None:
        stage(f"eval: {n_frames} frames of {source.name}, detections of {det_dir}")
        sd, det_tmp = _predict_partial(run_dir / "results_detections", detections=det_dir, **common)
        det_results = load_results(det_tmp)
        dm = evaluate(det_results, formulas=("published", "corrected"), categories=cfg.categories)
        extra["with_detections"] = metrics_json(dm) | {"detections": str(det_dir), "instances": sd.instances,
                                                      "pose_failures": sd.pose_failures,
                                                      "scales_corrected": sd.scales_corrected,
                                                      "poses_turned": sd.poses_turned,
                                                      "errors": as_json(error_split(det_results, cfg.categories))}
        if sd.unrefined:
            extra["with_detections"]["unrefined"] = _unrefined_json(sd.unrefined, cfg)
        coco = det_dir / "coco_metrics.json"
        if coco.is_file():
            extra["detection"] = json.loads(coco.read_text())
    # both passes complete: their results replace the old ones, then the metrics and the report
    _swap_in(gt_tmp, run_dir / "results")
    if det_tmp is not None:
        _swap_in(det_tmp, run_dir / "results_detections")
    data = write_metrics(run_dir, summary | extra, s.chamfer_table(), run)
    plot_curves(metrics["published"], run_dir)
    images = []
    K = source.K
    shown = det_results if det_results is not None else results  # the paper's figures: poses on detections
    for k, r in enumerate(shown[: cfg.eval.box_images]):
        img = draw_results(read_color(r["image_path"] + "_color.png"), r, K)
        images.append(_write_png(run_dir / f"boxes_{k}.png", img))
    masks = []
    if det_dir is not None:
        from pipelines.data.frames import detections_path, read_detections

        for k, r in enumerate(results[: cfg.eval.box_images]):
            prefix = r["image_path"]
            det = read_detections(detections_path(det_dir, str(Path(prefix).relative_to(source.root))))
            masks.append(_write_png(run_dir / f"detections_{k}.png",
                                    draw_detections(read_color(prefix + "_color.png"), det,
                                                    names=cfg.categories.names)))
    write_report_md(run_dir, data, images, masks)
    return data


def _unrefined_json(results: list[dict], cfg: PipelineConfig) -> dict:
    """The published-IoU metrics of the poses before the refinement: what the network carries alone (with Umeyama
    and the scale check), as the paper's pipeline has no refinement."""
    from pipelines.evaluation.protocol import evaluate

    pub = evaluate(results, formulas=("published",), categories=cfg.categories)["published"]
    return {"published": pub.summary(), "per_class": {c: pub.summary(c) for c in pub.classes}}


def _write_png(path: Path, rgb: np.ndarray) -> str:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    atomic_write(path, lambda p: p.write_bytes(buf.tobytes()))
    return path.name
