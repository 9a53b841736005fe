"""`pipeline run train-eval`: meshes -> priors -> frames -> training -> poses -> metrics -> report.

Each stage skips itself when its outputs are present and complete: mesh instances and frames
are checked one by one (datagen resumes them), the priors file exists, training resumes from
its last checkpoint and is done when ``train_done.json`` matches the config. Evaluation (a minute
or less) always runs again, so the report always shows the last checkpoint. A second run of the
same command therefore only does what the first did not finish.

Run folder ``runs/<name>/`` (or ``--out``): ``config.yaml`` (resolved), ``checkpoints/last.pt``,
``train_log.csv``, ``results/*.pkl`` (NOCS layout), ``metrics.json``, ``report.md``,
``ap_iou.png``, ``ap_rotation.png``, ``ap_translation.png``, ``boxes_*.png``.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from datagen.configtools import config_hash, save_config, to_dict
from datagen.errors import UserError
from datagen.fileio import atomic_write, atomic_write_text, ensure_dir
from pipelines.config import PipelineConfig, load_pipeline_config


def stage(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def ensure_meshes(cfg: PipelineConfig) -> None:
    from datagen.library_cli import make_meshes

    for split in ("train", "val", "test"):
        n = getattr(cfg.meshes, split)
        if n:
            make_meshes("all", split, n, cfg.data.meshes, seed=cfg.meshes.seed, progress=False)


def fit_priors(priors: np.ndarray, n: int) -> np.ndarray:
    """The priors with ``n`` points each: all of them, or a farthest-point subset (lite models)."""
    from datagen.library import farthest_point_sampling

    if n == priors.shape[1]:
        return priors
    if n > priors.shape[1]:
        raise UserError(f"model.nv_prior is {n} but the priors have {priors.shape[1]} points")
    return np.stack([p[farthest_point_sampling(p.astype(np.float64), n)] for p in priors]).astype(np.float32)


def ensure_priors(cfg: PipelineConfig) -> tuple[np.ndarray, str]:
    """The category priors the model uses, (6, model.nv_prior, 3), and how they were made."""
    priors, how = _priors_file(cfg)
    if cfg.model.nv_prior < priors.shape[1]:
        how += f"; {cfg.model.nv_prior} farthest points of each"
    return fit_priors(priors, cfg.model.nv_prior), how


def _priors_file(cfg: PipelineConfig) -> tuple[np.ndarray, str]:
    from datagen.library import GENERATOR
    from datagen.priors import build_priors, load_priors

    p = cfg.priors
    if p.source != "build":
        return load_priors(p.source), f"loaded from {p.source}"
    # The generator's hash is in the name: after a change to the shape code the library's
    # instances are regenerated, and priors built from the old ones must not be taken for theirs.
    path = Path(cfg.data.meshes) / f"priors_n{p.per_category}_s{cfg.meshes.seed}_it{p.iterations}_g{GENERATOR[:12]}.npy"
    how = (f"Chamfer barycentre of {p.per_category} training instances per category "
           f"({p.iterations} iterations), {path}")
    if path.is_file():
        return load_priors(path), how
    stage(f"priors: building from {p.per_category} training instances per category")
    priors = build_priors(p.per_category, cfg.meshes.seed, p.iterations)
    atomic_write(path, lambda f: np.save(f, priors))
    return priors, how


def ensure_dataset(cfg: PipelineConfig, workers: int) -> None:
    from datagen.shards import render_shard

    render_shard(config=cfg.data, shard=0, num_shards=1, out=cfg.dataset_root, frames=None, workers=workers,
                 seed=None, split=None)


def _eval_source(cfg: PipelineConfig):
    from pipelines.train import resolve_source

    return resolve_source(cfg.eval.source, cfg)


def make_validator(cfg: PipelineConfig, priors: np.ndarray):
    """Quick validation: 5°5cm, 10°5cm and 3D50 on the first ``train.val_frames`` eval frames."""
    from pipelines.metrics import evaluate
    from pipelines.predict import predict

    source = _eval_source(cfg)

    def validate(net, epoch: int) -> dict:
        s = predict(net, source, priors, cfg.model.img_size, cfg.model.n_pts, max_frames=cfg.train.val_frames,
                    batch_size=cfg.eval.batch_size, seed=cfg.eval.seed, progress=False)
        net.train()
        if not s.results:
            return {}
        m = evaluate(s.results, formulas=("published",))["published"].summary()
        return {"5deg5cm": m["5deg5cm"], "10deg5cm": m["10deg5cm"], "3D50": m["3D50"]}

    return validate


def run_train_eval(config: str | Path, out: str | Path | None = None, workers: int = 2, progress: bool = True,
                   overrides: tuple[str, ...] | list[str] = ()) -> Path:
    cfg = load_pipeline_config(config, overrides)
    run_dir = ensure_dir(out or Path("runs") / cfg.name)
    save_config(cfg, run_dir / "config.yaml")
    t_all = time.perf_counter()

    stage(f"meshes: {cfg.data.meshes}")
    ensure_meshes(cfg)
    priors, priors_how = ensure_priors(cfg)
    if not cfg.train.sources or not cfg.eval.source.root:
        stage(f"frames: rendering {cfg.dataset_root} (complete frames are skipped)")
        ensure_dataset(cfg, workers)

    done_path = run_dir / "train_done.json"
    chash = config_hash(to_dict(cfg.model) | {"train": to_dict(cfg.train), "data": to_dict(cfg.data)})
    done = json.loads(done_path.read_text()) if done_path.is_file() else {}
    if done.get("config_hash") == chash and (run_dir / "checkpoints" / "last.pt").is_file():
        stage("train: complete, skipped")
    else:
        from pipelines.train import train

        stage(f"train: {cfg.model.rgb} + {cfg.model.point} ({cfg.model.variant}), {cfg.train.epochs} epochs")
        t0 = time.perf_counter()
        res = train(cfg, run_dir, priors, resume=True, validate=make_validator(cfg, priors), progress=progress)
        done = {"config_hash": chash, "epochs": res.epochs, "stopped_by_budget": res.stopped_by_budget,
                "minutes": done.get("minutes", 0.0) + (time.perf_counter() - t0) / 60}
        atomic_write_text(done_path, json.dumps(done, indent=1) + "\n")

    evaluate_run(cfg, run_dir, priors, priors_how, done, progress=progress)
    stage(f"done in {(time.perf_counter() - t_all) / 60:.1f} min: {run_dir / 'report.md'}")
    return run_dir


def evaluate_run(cfg: PipelineConfig, run_dir: Path, priors: np.ndarray, priors_how: str, train_facts: dict,
                 checkpoint: Path | None = None, progress: bool = True) -> dict:
    """Predictions -> results pickles -> metrics.json -> report.md, plots and box images."""
    from datagen.nocs_io import read_color
    from model.registry import count_parameters
    from pipelines.drawing import draw_results
    from pipelines.evaluate import load_results, metrics_json
    from pipelines.metrics import evaluate
    from pipelines.predict import predict
    from pipelines.report import plot_curves, write_metrics, write_report_md
    from pipelines.train import load_model, resolve_device

    ckpt = checkpoint or run_dir / "checkpoints" / "last.pt"
    net, mcfg, state = load_model(ckpt)
    device = resolve_device(cfg.train.device)
    net = net.to(device)
    source = _eval_source(cfg)
    res_dir = ensure_dir(run_dir / "results")
    n_frames = len(source.prefixes) if not cfg.eval.max_frames else min(cfg.eval.max_frames, len(source.prefixes))
    stage(f"eval: {n_frames} frames of {source.name}")
    for old in res_dir.glob("*.pkl"):
        old.unlink()
    s = predict(net, source, priors, mcfg.img_size, mcfg.n_pts, max_frames=n_frames, batch_size=cfg.eval.batch_size,
                seed=cfg.eval.seed, results_dir=res_dir, progress=progress,
                detections=cfg.eval.detections if cfg.eval.masks == "detections" else None)
    if not s.results:
        raise UserError(f"no evaluation frame could be read from {source.root}")
    results = load_results(res_dir)
    metrics = evaluate(results, formulas=("published", "corrected"))
    summary = metrics_json(metrics)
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
        "batch_size": cfg.train.batch_size, "train_minutes": float(train_facts.get("minutes", 0.0)),
        "stopped_by_budget": bool(train_facts.get("stopped_by_budget", False)),
        "device": torch.cuda.get_device_name(device) if device.type == "cuda"
        else f"CPU ({platform.machine()}, {torch.get_num_threads()} threads)",
        "eval_instances": s.instances, "pose_failures": s.pose_failures, "eval_seconds": round(s.seconds, 1),
        "skipped_frames": s.skipped_frames, "priors": priors_how, "config": str(run_dir / "config.yaml"),
    }
    data = write_metrics(run_dir, summary, s.chamfer_table(), run)
    plot_curves(metrics["published"], run_dir)
    images = []
    K = source.K
    for k, r in enumerate(results[: cfg.eval.box_images]):
        rgb = read_color(r["image_path"] + "_color.png")
        img = draw_results(rgb, r, K)
        name = f"boxes_{k}.png"
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        atomic_write(run_dir / name, lambda p, buf=buf: p.write_bytes(buf.tobytes()))
        images.append(name)
    write_report_md(run_dir, data, images)
    return data
