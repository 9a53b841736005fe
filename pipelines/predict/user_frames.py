"""`pipeline predict`: 6D poses and sizes of a run's categories in a user's own RGB-D frames.

Input: a folder searched recursively for ``<prefix>_color.png`` with ``<prefix>_depth.png`` beside it
(NOCS layout; depth uint16 or CAMERA's composed 3-channel encoding, as the loaders read it), or one
colour image with ``--depth``. Depth is in millimetres unless ``depth_scale`` (millimetres per depth
unit) says otherwise. Intrinsics: ``--intrinsics FILE.json`` or the four flags, else
``intrinsics.json`` at the input's root (the project's datasets have one); none is an error.

Instances: the run's detector (score >= ``min_score``), or given masks (``--masks``: a folder in the
detections layout of ``pipeline detect``, ``results_<last three prefix parts>.pkl``). Each goes
through the run's pose network (the SPD crop recipe, no augmentation) and Umeyama + RANSAC, exactly
as ``pipeline eval`` does, with the scale checked against the depth (within the training sizes the
checkpoint stores) where the run's config has ``eval.scale_check``, and the pose refined against the
depth where it has ``eval.refine``.

Output under ``out``, per frame (prefix relative to the input's root): ``<prefix>_poses.json``
(objects: category, score, cam_T_obj 4 x 4 = [sR | t] in the OpenCV camera frame, metres; scale s;
size in NOCS units and metres; the 8 box corners in the camera frame and their pixels; the mask's
box [x1, y1, x2, y2]), ``<prefix>_poses.png`` (3D boxes, axes, category and score drawn) and
``results/<prefix with _>.pkl`` (the NOCS results layout; ground truth filled from a ``_label.pkl``
beside the frame when there is one, so that ``pipeline evaluate-results`` can score it). A frame
that fails is reported with its reason and counted; the others go on.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections import Counter
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from tqdm import tqdm

from common import safe_pickle
from common.errors import UserError
from common.fileio import atomic_write, atomic_write_text, ensure_dir
from datagen.categories import NOCS_NAMES, CategorySet
from datagen.nocs_io import decode_depth
from pipelines.data.frames import detections_path, read_detections
from pipelines.data.samples import crop_inputs
from pipelines.device import intra_op_threads
from pipelines.evaluation.drawing import box_corners, category_color, draw_pose, project
from pipelines.evaluation.predictions import StageTimes, depth_job, network_estimates, pose_outputs
from pipelines.evaluation.results import write_results
from pipelines.pose.depth_stages import DepthMM, DepthResult, DepthStages, resolve_workers


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None  # when the file names the image size
    height: int | None = None
    source: str = "flags"

    @property
    def K(self) -> tuple[float, float, float, float]:
        return (self.fx, self.fy, self.cx, self.cy)

    def check(self, height: int, width: int, what: str) -> None:
        """The intrinsics must fit an image of this size: one line naming ``what`` when not."""
        if self.width is not None and (self.width, self.height) != (width, height):
            raise UserError(f"{what}: the image is {width} x {height} but the intrinsics ({self.source}) are for "
                            f"{self.width} x {self.height}")
        if not (0 < self.cx < width and 0 < self.cy < height):
            raise UserError(f"{what}: principal point ({self.cx}, {self.cy}) of the intrinsics ({self.source}) lies "
                            f"outside the {width} x {height} image")


def read_intrinsics(path: str | Path) -> Intrinsics:
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        vals = {k: float(d[k]) for k in ("fx", "fy", "cx", "cy")}
    except FileNotFoundError:
        raise UserError(f"intrinsics file not found: {path}") from None
    except (ValueError, KeyError, TypeError):
        raise UserError(f"{path}: intrinsics must be JSON with numbers fx, fy, cx, cy (and optionally width, "
                        f"height)") from None
    if vals["fx"] <= 0 or vals["fy"] <= 0:
        raise UserError(f"{path}: fx and fy must be positive")
    size = (int(d["width"]), int(d["height"])) if "width" in d and "height" in d else (None, None)
    return Intrinsics(**vals, width=size[0], height=size[1], source=str(path))


def resolve_intrinsics(input_root: Path, file: str | None, flags: tuple | None) -> Intrinsics:
    if file:
        return read_intrinsics(file)
    if flags is not None and any(v is not None for v in flags):
        if any(v is None for v in flags):
            raise UserError("give all four of --fx --fy --cx --cy (or --intrinsics FILE.json)")
        if flags[0] <= 0 or flags[1] <= 0:
            raise UserError("--fx and --fy must be positive")
        return Intrinsics(*map(float, flags))
    found = input_root / "intrinsics.json"
    if found.is_file():
        return read_intrinsics(found)
    raise UserError(f"no intrinsics: {found} does not exist; give --intrinsics FILE.json or --fx --fy --cx --cy")


@dataclass(frozen=True)
class FrameInput:
    name: str  # the prefix relative to the input's root
    color: Path
    depth: Path | None  # None: missing


def find_frames(path: str | Path, depth: str | None = None) -> tuple[Path, list[FrameInput]]:
    """(the input's root, its frames): a folder searched recursively, or one colour image with ``depth``."""
    path = Path(path)
    if path.is_file():
        if depth is None:
            raise UserError(f"{path} is one image: give its depth with --depth FILE")
        if not Path(depth).is_file():
            raise UserError(f"depth file not found: {depth}")
        name = path.name[: -len("_color.png")] if path.name.endswith("_color.png") else path.stem
        return path.parent, [FrameInput(name, path, Path(depth))]
    if not path.is_dir():
        raise UserError(f"input not found: {path}")
    if depth is not None:
        raise UserError("--depth goes with one colour image as --input, not a folder")
    frames = []
    for c in sorted(path.rglob("*_color.png")):
        prefix = str(c)[: -len("_color.png")]
        d = Path(prefix + "_depth.png")
        frames.append(FrameInput(str(Path(prefix).relative_to(path)), c, d if d.is_file() else None))
    if not frames:
        raise UserError(f"no <prefix>_color.png under {path}")
    return path, frames


def load_rgbd(frame: FrameInput, depth_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB and (H, W) uint16 millimetres; UserError naming the file for every bad input."""
    if frame.depth is None:
        raise UserError(f"depth file missing for {frame.color} (expected {frame.name}_depth.png beside it)")
    bgr = cv2.imread(str(frame.color), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError(f"colour image unreadable: {frame.color}")
    raw = cv2.imread(str(frame.depth), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise UserError(f"depth image unreadable: {frame.depth}")
    if not (raw.dtype == np.uint16 and raw.ndim == 2) and not (raw.ndim == 3 and raw.dtype == np.uint8):
        raise UserError(f"{frame.depth}: depth must be 16-bit single-channel (or CAMERA's composed 3-channel), "
                        f"got {raw.dtype} with {1 if raw.ndim == 2 else raw.shape[2]} channel(s)")
    depth = decode_depth(raw)
    if depth.shape != bgr.shape[:2]:
        raise UserError(f"{frame.depth}: depth is {depth.shape[1]} x {depth.shape[0]} but the colour image is "
                        f"{bgr.shape[1]} x {bgr.shape[0]}")
    if not depth.any():
        raise UserError(f"{frame.depth}: depth is zero everywhere")
    if depth_scale != 1.0:
        depth = np.clip(np.round(depth.astype(np.float64) * depth_scale), 0, 65535).astype(np.uint16)
    return np.ascontiguousarray(bgr[:, :, ::-1]), depth


@dataclass
class PredictRun:
    frames: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    objects: Counter = field(default_factory=Counter)
    names: tuple[str, ...] = NOCS_NAMES  # the run's categories, in class-id order
    seconds: dict = field(default_factory=lambda: {"read": 0.0, "detection": 0.0, "network": 0.0,
                                                   "pose stages": 0.0, "write": 0.0})

    def table(self) -> str:
        n = max(self.frames, 1)
        lines = [f"frames: {self.frames} done, {len(self.failed)} failed",
                 "objects: " + (", ".join(f"{c} {self.objects[c]}" for c in self.names if self.objects[c]) or "none"),
                 "| stage | seconds | frames/s |", "|---|---|---|"]
        for k, v in self.seconds.items():
            lines.append(f"| {k} | {v:.1f} | {n / v:.2f} |" if v > 0 else f"| {k} | 0.0 | - |")
        return "\n".join(lines)


def _instances(det: dict, min_score: float, n_classes: int) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
    """(class_id, score, roi [y1, x1, y2, x2], mask (H, W) bool) of the usable detections."""
    out = []
    masks = np.asarray(det["masks"])
    scores = np.asarray(det["scores"], dtype=np.float64).reshape(-1)
    classes = np.asarray(det["class_ids"]).reshape(-1)
    rois = np.asarray(det["rois"]).reshape(-1, 4) if np.size(det["rois"]) else np.zeros((0, 4))
    if masks.ndim != 3 or not len(classes) == len(scores) == len(rois) == masks.shape[2]:
        raise UserError(f"detections must hold masks (H, W, N) and N class_ids, scores and rois; got masks "
                        f"{masks.shape}, {len(classes)} class_ids, {len(scores)} scores, {len(rois)} rois")
    for k, c in enumerate(classes):
        if 1 <= int(c) <= n_classes and scores[k] >= min_score:
            out.append((int(c), float(scores[k]), rois[k], masks[:, :, k].astype(bool)))
    return out


def _ground_truth(prefix: Path, n_models: dict) -> dict:
    """gt_* of the NOCS results layout from a _label.pkl beside the frame (empty without one)."""
    from datagen.nocs_io import read_label
    from pipelines.data.size_prior import model_size

    lab_path = Path(f"{prefix}_label.pkl")
    if not lab_path.is_file():
        return {"gt_class_ids": np.zeros(0, np.int64), "gt_bboxes": np.zeros((0, 4), np.int64),
                "gt_RTs": np.zeros((0, 4, 4)), "gt_scales": np.zeros((0, 3)), "gt_handle_visibility": np.zeros(0)}
    lab = read_label(lab_path)
    n = len(lab["instance_ids"])
    RTs = np.zeros((n, 4, 4))
    for i in range(n):
        RTs[i, :3, :3] = float(np.asarray(lab["scales"][i]).reshape(-1)[0]) * np.asarray(lab["rotations"][i])
        RTs[i, :3, 3], RTs[i, 3, 3] = lab["translations"][i], 1.0
    sizes = [model_size(np.asarray(n_models[m])) if m in n_models else np.asarray(lab["size"][i])
             for i, m in enumerate(lab["model_list"])]
    return {"gt_class_ids": np.asarray(lab["class_ids"], np.int64),
            "gt_bboxes": np.asarray(lab["bboxes"]).reshape(-1, 4),
            "gt_RTs": RTs, "gt_scales": np.asarray(sizes).reshape(-1, 3),
            "gt_handle_visibility": np.asarray(lab.get("handle_visibility", np.ones(n)), np.int64).reshape(-1)}


def _object_models(root: Path) -> dict:
    """model_id -> points of every ``obj_models/*.pkl`` at the input's root (GT sizes; mugs in the mug frame)."""
    models = {}
    for p in sorted((root / "obj_models").glob("*.pkl")) if (root / "obj_models").is_dir() else []:
        if p.name == "mug_meta.pkl":
            continue
        try:
            models.update(safe_pickle.load(p))
        except safe_pickle.UnsafePickle:  # a payload: refused with its one line, never run
            raise
        except (UserError, TypeError, ValueError):
            continue  # not a models file: sizes then come from the label
    return models


class RunModels(NamedTuple):
    cfg: Any  # PipelineConfig
    net: Any  # the pose network, eval mode
    mcfg: Any  # its ModelConfig
    priors: np.ndarray  # (K, nv_prior, 3), the run's own
    detector: Any  # a detector of train.open_detector (Mask R-CNN or depth), or None with --masks
    dc: Any  # its DetectorConfig (the run config's thresholds), or None
    size_range: np.ndarray | None  # (K, 2) the training sizes the scale check keeps to (pipelines.data.size_prior)
    categories: Any  # the datagen.categories.CategorySet the checkpoint was trained for


def run_config(path: Path, cats: CategorySet, what: str):
    """A run's config with its categories as ``what`` (its checkpoint) records them: name, symmetry, size range,
    synset, class id by order. Predicting needs no category's source, so a run folder copied alone (without its
    mesh folders, ShapeNetCore or generator modules) predicts as it did where it was trained."""
    from common.configtools import read_yaml_mapping
    from datagen.categories import described_entries
    from pipelines.config import pipeline_config_from_dict

    raw = read_yaml_mapping(path)
    data = raw.get("data")
    if isinstance(data, dict):
        entries = list(data.get("categories") or ())
        named = [e if isinstance(e, str) else e.get("name") if isinstance(e, dict) else None for e in entries]
        differs = (len(entries) != len(cats) or any(n and n != c for n, c in zip(named, cats.names))) if entries \
            else not cats.is_nocs
        if differs:
            listed = ", ".join(n or "?" for n in named) if entries else "the NOCS six"
            raise UserError(f"{what} was made for the categories [{', '.join(cats.names)}], its run's config {path} "
                            f"lists [{listed}]")
        raw = dict(raw, data=dict(data, categories=described_entries(cats)))
    return pipeline_config_from_dict(raw, str(path))


def load_run(run: str | Path, device: str, detector: bool) -> RunModels:
    """The networks, configs and priors of a train-eval run folder."""
    from pipelines.checkpoints import checkpoint_categories, load_model
    from pipelines.detection.train import checkpoint_path, open_detector
    from pipelines.device import resolve_device

    run = Path(run)
    if not (run / "config.yaml").is_file():
        raise UserError(f"{run} is not a run folder of pipeline run train-eval (no config.yaml)")
    ckpt = run / "checkpoints" / "last.pt"
    if not ckpt.is_file():
        raise UserError(f"run folder {run} has no pose checkpoint ({ckpt})")
    net, mcfg, state = load_model(ckpt)
    cats = checkpoint_categories(state, ckpt)
    cfg = run_config(run / "config.yaml", cats, f"checkpoint {ckpt}")
    if mcfg.n_cat != len(cats):
        raise UserError(f"{ckpt} has {mcfg.n_cat} category heads for its {len(cats)} categories")
    dev = resolve_device(device)
    net = net.to(dev).eval()
    pri = run / "priors.npy"
    if pri.is_file():
        priors = np.load(pri)
    else:  # runs made before the run folder kept its priors
        from pipelines.data.prepare import ensure_priors

        priors, _ = ensure_priors(cfg)
    from pipelines.checkpoints import check_priors

    check_priors(state, priors, f"checkpoint {ckpt}")
    if priors.shape != (len(cats), mcfg.nv_prior, 3):
        raise UserError(f"{pri}: priors are {priors.shape}, the checkpoint needs {(len(cats), mcfg.nv_prior, 3)}")
    det = dc = None
    if detector:
        dpath = checkpoint_path(run)
        if not dpath.is_file():
            raise UserError(f"run folder {run} has no detector checkpoint ({dpath}); give --masks DIR instead")
        # the run's thresholds (its checkpoint's architecture is checked against the run's config)
        det, _ = open_detector(dpath, expect=cfg.detector, thresholds=cfg.detector, categories=cats)
        dc = det.dc
        det = det.to(dev)
    from pipelines.data.size_prior import checkpoint_size_range

    return RunModels(cfg, net, mcfg, priors, det, dc, checkpoint_size_range(state, f"checkpoint {ckpt}", len(cats)),
                     cats)


def predict_frames(run: str | Path, input: str | Path, out: str | Path, intrinsics: str | None = None,
                   flags: tuple | None = None, depth: str | None = None, depth_scale: float = 1.0,
                   masks: str | None = None, min_score: float | None = None, device: str = "auto",
                   batch_size: int = 4, seed: int = 0, progress: bool = True,
                   pose_workers: int | str | None = None, threads: int | None = None) -> PredictRun:
    """Runs detection (or given masks), the pose network and Umeyama on every input frame; see the module doc.
    ``pose_workers``: processes for the depth stages, ``threads``: torch's intra-op threads of the networks (None:
    the run's ``eval.pose_workers`` and ``eval.threads``)."""
    if not depth_scale > 0:
        raise UserError(f"--depth-scale must be positive, got {depth_scale}")
    if batch_size < 1:
        raise UserError(f"--batch-size must be >= 1, got {batch_size}")
    if threads is not None and threads < 0:
        raise UserError(f"--threads must be >= 0, got {threads}")
    root, frames = find_frames(input, depth)
    intr = resolve_intrinsics(root, intrinsics, flags)
    cfg, net, mcfg, priors, det_net, dc, sizes, cats = load_run(run, device, detector=masks is None)
    if masks is not None and not Path(masks).is_dir():
        raise UserError(f"masks folder not found: {masks}")
    thr = min_score if min_score is not None else (dc.min_score if dc is not None else 0.0)
    out = ensure_dir(out)
    models = _object_models(root)
    summary = PredictRun(names=cats.names)
    rng = np.random.default_rng(seed)
    times = StageTimes()
    workers = resolve_workers(cfg.eval.pose_workers if pose_workers is None else pose_workers, len(frames)) \
        if cfg.eval.scale_check or cfg.eval.refine else 0
    with intra_op_threads(cfg.eval.threads if threads is None else threads), DepthStages(workers) as stages:
        _predict_loop(frames, batch_size, depth_scale, intr, det_net, masks, thr, net, mcfg, priors, root, out,
                      models, rng, times, summary, cfg, sizes, cats, stages, progress)
        with _pose_stage_clock(times, summary):
            stages.close()  # the last frames' depth stages
    summary.seconds["pose stages"] = times.umeyama
    summary.seconds["network"] = times.network
    return summary


def _predict_loop(frames, batch_size, depth_scale, intr, det_net, masks, thr, net, mcfg, priors, root, out, models,
                  rng, times, summary, cfg, sizes, cats, stages: DepthStages, progress: bool) -> None:
    for b0 in tqdm(range(0, len(frames), batch_size), desc="predict", unit="batch", disable=not progress):
        batch, loaded = frames[b0 : b0 + batch_size], []
        t = time.perf_counter()
        for f in batch:
            try:
                rgb, dep = load_rgbd(f, depth_scale)
                intr.check(*dep.shape, str(f.color))
                loaded.append((f, rgb, dep))
            except UserError as e:
                summary.failed.append((f.name, str(e)))
        summary.seconds["read"] += time.perf_counter() - t
        if not loaded:
            continue
        t = time.perf_counter()
        if det_net is not None:
            depths = [x[2].astype(np.float32) / 1000.0 for x in loaded] if det_net.needs_depth else []
            found = det_net.detect([x[1] for x in loaded], depths, intr.K, [x[0].name for x in loaded])
            dets = [d.spd(thr) for d in found]
        else:
            dets = []
            for f, _, _ in loaded:
                try:
                    dets.append(read_detections(detections_path(masks, f.name)))
                except UserError as e:
                    dets.append(e)
        summary.seconds["detection"] += time.perf_counter() - t
        for (f, rgb, dep), det in zip(loaded, dets):
            if isinstance(det, UserError):
                summary.failed.append((f.name, str(det)))
                continue
            try:
                _one_frame(f, rgb, dep, det, thr, intr, net, mcfg, priors, root, out, models, rng, times, summary,
                           cfg.eval.scale_check, sizes if cfg.eval.size_range else None, cfg.eval.refine,
                           cfg.eval.refine_span_deg.as_tuple(cats.names), cats, stages)
            except FRAME_ERRORS as e:
                summary.failed.append((f.name, _reason(e)))


FRAME_ERRORS = (UserError, ValueError, KeyError, IndexError)  # the last three: a malformed masks or label file


def _reason(e: Exception) -> str:
    return str(e) if isinstance(e, UserError) else f"{type(e).__name__}: {e}"


def _one_frame(f, rgb, dep, det, thr, intr, net, mcfg, priors, root, out, models, rng, times, summary,
               scale_check: bool, size_range: np.ndarray | None, refine: bool, spans: tuple[float, ...],
               cats, stages: DepthStages) -> None:
    """A frame's instances through the network and Umeyama, then its depth stages (``stages``), whose result
    ``_write_frame`` writes."""
    insts = _instances(det, thr, len(cats))
    if any(m.shape != dep.shape for _, _, _, m in insts):
        raise UserError(f"{f.name}: its masks are not {dep.shape[1]} x {dep.shape[0]}")
    samples, kept = [], []
    for c, score, roi, m in insts:
        smp = crop_inputs(rgb, dep, m, roi, intr.K, mcfg.img_size, mcfg.n_pts, None, False)
        if smp is None:  # fewer than 64 pixels with depth: no pose, as in SPD
            continue
        smp.update({"cat_id": np.int64(c - 1), "prior": priors[c - 1].astype(np.float32)})
        samples.append(smp)
        kept.append((c, score, roi, m))
    depth = DepthMM(dep, intr.K) if scale_check or refine else None
    found = network_estimates(net, samples, 16, rng, times)
    job = depth_job(samples, found, depth, size_range, scale_check, refine, spans, cats)
    with _pose_stage_clock(times, summary):  # a frame's stages here, or a wait for a worker's
        stages.submit(job, partial(_write_frame, f, rgb, kept, job.cat_ids, found, intr, root, out, models, summary,
                                   cats), on_error=lambda e: summary.failed.append((f.name, _reason(e))))


@contextlib.contextmanager
def _pose_stage_clock(times: StageTimes, summary: PredictRun):
    """Adds the block's seconds to the pose stages', less those the frames' writing took inside it (the results
    handed on write their frames from within ``submit`` and ``close``)."""
    t, w0 = time.perf_counter(), summary.seconds["write"]
    try:
        yield
    finally:
        times.umeyama += time.perf_counter() - t - (summary.seconds["write"] - w0)


def _write_frame(f, rgb, kept, cat_ids, found, intr, root, out, models, summary, cats, done: DepthResult) -> None:
    """The frame's poses (JSON), its drawn boxes (PNG) and its results pickle; a failure is the frame's."""
    t = time.perf_counter()
    try:
        _write_outputs(f, rgb, kept, pose_outputs(found, done, cat_ids, cats), intr, root, out, models, summary,
                       cats)
    except FRAME_ERRORS as e:
        summary.failed.append((f.name, _reason(e)))
    summary.seconds["write"] += time.perf_counter() - t


def _write_outputs(f, rgb, kept, ests, intr, root, out, models, summary, cats) -> None:
    objects, img = [], rgb
    for (c, score, _roi, m), (est, *_) in zip(kept, ests):
        sRT, size = est.sRT, est.size
        corners = box_corners(sRT, size)
        s = float(np.cbrt(abs(np.linalg.det(sRT[:3, :3]))))
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        objects.append({
            "category": cats.names[c - 1], "class_id": c, "score": round(score, 4), "pose_ok": bool(est.ok),
            "cam_T_obj": np.round(sRT, 6).tolist(), "scale": round(s, 6), "size_nocs": np.round(size, 6).tolist(),
            "size_m": np.round(size * s, 6).tolist(), "corners_cam": np.round(corners, 6).tolist(),
            "corners_px": np.round(project(corners, intr.K), 2).tolist(),
            "mask_box": [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]})
        img = draw_pose(img, sRT, size, intr.K, category_color(c - 1), f"{cats.names[c - 1]} {score:.2f}")
        summary.objects[cats.names[c - 1]] += 1
    base = out / f.name
    doc = {"frame": f.name, "color": str(f.color), "depth": str(f.depth), "intrinsics": list(intr.K),
           "objects": objects}
    atomic_write_text(Path(f"{base}_poses.json"), json.dumps(doc, indent=1) + "\n")
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    atomic_write(Path(f"{base}_poses.png"), lambda p: p.write_bytes(buf.tobytes()))
    result = {"image_path": str(root / f.name), **_ground_truth(root / f.name, models),
              "pred_class_ids": np.asarray([k[0] for k in kept], np.int64),
              "pred_bboxes": np.asarray([k[2] for k in kept], np.int64).reshape(-1, 4),
              "pred_scores": np.asarray([k[1] for k in kept], np.float64),
              "pred_RTs": np.stack([o.estimate.sRT for o in ests]) if ests else np.zeros((0, 4, 4)),
              "pred_scales": np.stack([o.estimate.size for o in ests]) if ests else np.zeros((0, 3))}
    write_results(out / "results" / f"{f.name.replace('/', '_')}.pkl", result)
    summary.frames += 1

