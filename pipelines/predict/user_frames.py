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

import json
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from common import safe_pickle
from common.errors import UserError
from common.fileio import atomic_write, atomic_write_text, ensure_dir
from datagen.categories import NOCS_NAMES, CategorySet
from pipelines.data.frames import detections_path, read_detections
from pipelines.data.samples import crop_inputs
from pipelines.device import intra_op_threads
from pipelines.evaluation.drawing import category_color, draw_pose, project
from pipelines.evaluation.results import frame_result, label_ground_truth, no_ground_truth, write_results
from pipelines.pose.depth_stages import resolve_workers
from pipelines.pose.frame_poses import FramePoser, PoseContext, PoseOutput
from pipelines.pose.geometry import SIGN_BIT_ORDER, box_corners
from pipelines.predict.inputs import FrameInput, Intrinsics, find_frames, load_rgbd, resolve_intrinsics
from pipelines.predict.run_folder import load_run

POSE_BATCH = 16  # instances a pose-network batch: the frames' instances, not ``batch_size`` frames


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


def predict_frames(run: str | Path, input: str | Path, out: str | Path, intrinsics: str | None = None,
                   flags: tuple | None = None, depth: str | None = None, depth_scale: float = 1.0,
                   masks: str | None = None, min_score: float | None = None, device: str = "auto",
                   batch_size: int = 4, seed: int = 0, progress: bool = True,
                   pose_workers: int | str | None = None, threads: int | None = None,
                   overrides: Sequence[str] = ()) -> PredictRun:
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
    cfg, net, mcfg, priors, det_net, dc, sizes, cats = load_run(run, device, detector=masks is None,
                                                                overrides=overrides)
    if masks is not None and not Path(masks).is_dir():
        raise UserError(f"masks folder not found: {masks}")
    thr = min_score if min_score is not None else (dc.min_score if dc is not None else 0.0)
    setup = UserFrames(intr=intr, root=root, out=ensure_dir(out), models=_object_models(root), categories=cats,
                       detector=det_net, masks=masks, min_score=thr, depth_scale=depth_scale, img_size=mcfg.img_size,
                       n_pts=mcfg.n_pts, priors=priors, reject_frayed=cfg.eval.reject_frayed)
    summary = PredictRun(names=cats.names)
    context = PoseContext(net, cats, batch_size=POSE_BATCH, scale_check=cfg.eval.scale_check,
                          size_range=sizes if cfg.eval.size_range else None, refine=cfg.eval.refine,
                          spans=cfg.eval.refine_span_deg.as_tuple(cats.names), support=cfg.eval.refine_support)
    workers = resolve_workers(cfg.eval.pose_workers if pose_workers is None else pose_workers, len(frames)) \
        if context.uses_depth else 0
    with intra_op_threads(cfg.eval.threads if threads is None else threads), \
            FramePoser(context, np.random.default_rng(seed), workers) as poser:
        _predict_loop(frames, setup, poser, summary, batch_size, progress)
    summary.seconds["pose stages"] = poser.times.pose_stages
    summary.seconds["network"] = poser.times.network
    return summary


@dataclass(frozen=True)
class UserFrames:
    """What every frame of a ``pipeline predict`` shares: the intrinsics, the input's root and its object
    models, the output folder, the categories, where instances come from (the detector, or a masks folder) and
    the pose network's crop (img_size, n_pts) and priors."""

    intr: Intrinsics
    root: Path
    out: Path
    models: dict  # model id -> points, from obj_models/ at the input's root (ground-truth sizes)
    categories: CategorySet
    detector: object | None  # the run's detector (``detection.train.open_detector``), None with ``masks``
    masks: str | None
    min_score: float
    depth_scale: float
    img_size: int
    n_pts: int
    priors: np.ndarray  # (K, nv_prior, 3)
    reject_frayed: bool = False  # the masks' frayed edges left out (eval.reject_frayed)


def _predict_loop(frames: list[FrameInput], setup: UserFrames, poser: FramePoser, summary: PredictRun,
                  batch_size: int, progress: bool) -> None:
    for b0 in tqdm(range(0, len(frames), batch_size), desc="predict", unit="batch", disable=not progress):
        batch, loaded = frames[b0 : b0 + batch_size], []
        t = time.perf_counter()
        for f in batch:
            try:
                rgb, dep = load_rgbd(f, setup.depth_scale)
                setup.intr.check(*dep.shape, str(f.color))
                loaded.append((f, rgb, dep))
            except UserError as e:
                summary.failed.append((f.name, str(e)))
        summary.seconds["read"] += time.perf_counter() - t
        if not loaded:
            continue
        t = time.perf_counter()
        det_net = setup.detector
        if det_net is not None:
            depths = [x[2].astype(np.float32) / 1000.0 for x in loaded] if det_net.needs_depth else []
            found = det_net.detect([x[1] for x in loaded], depths, setup.intr.K, [x[0].name for x in loaded])
            dets = [d.spd(setup.min_score) for d in found]
        else:
            dets = []
            for f, _, _ in loaded:
                try:
                    dets.append(read_detections(detections_path(setup.masks, f.name)))
                except UserError as e:
                    dets.append(e)
        summary.seconds["detection"] += time.perf_counter() - t
        for (f, rgb, dep), det in zip(loaded, dets):
            if isinstance(det, UserError):
                summary.failed.append((f.name, str(det)))
                continue
            try:
                _one_frame(setup, poser, summary, f, rgb, dep, det)
            except FRAME_ERRORS as e:
                summary.failed.append((f.name, _reason(e)))


FRAME_ERRORS = (UserError, ValueError, KeyError, IndexError)  # the last three: a malformed masks or label file


def _reason(e: Exception) -> str:
    return str(e) if isinstance(e, UserError) else f"{type(e).__name__}: {e}"


def _one_frame(setup: UserFrames, poser: FramePoser, summary: PredictRun, f: FrameInput, rgb: np.ndarray,
               dep: np.ndarray, det: dict) -> None:
    """A frame's instances through the per-frame path, whose outputs ``_write_frame`` writes."""
    insts = _instances(det, setup.min_score, len(setup.categories))
    if any(m.shape != dep.shape for _, _, _, m in insts):
        raise UserError(f"{f.name}: its masks are not {dep.shape[1]} x {dep.shape[0]}")
    samples, kept = [], []
    for c, score, roi, m in insts:
        smp = crop_inputs(rgb, dep, m, roi, setup.intr.K, setup.img_size, setup.n_pts, None, False,
                          setup.reject_frayed)
        if smp is None:  # fewer than 64 pixels with depth: no pose, as in SPD
            continue
        smp.update({"cat_id": np.int64(c - 1), "prior": setup.priors[c - 1].astype(np.float32)})
        samples.append(smp)
        kept.append((c, score, roi, m))
    poser.submit(samples, dep, setup.intr.K, partial(_write_frame, setup, summary, f, rgb, kept),
                 on_error=lambda e: summary.failed.append((f.name, _reason(e))))


def _write_frame(setup: UserFrames, summary: PredictRun, f: FrameInput, rgb: np.ndarray, kept: list,
                 outputs: list[PoseOutput]) -> None:
    """The frame's poses (JSON), its drawn boxes (PNG) and its results pickle; a failure is the frame's."""
    t = time.perf_counter()
    try:
        _write_outputs(setup, summary, f, rgb, kept, outputs)
    except FRAME_ERRORS as e:
        summary.failed.append((f.name, _reason(e)))
    summary.seconds["write"] += time.perf_counter() - t


def _write_outputs(setup: UserFrames, summary: PredictRun, f: FrameInput, rgb: np.ndarray, kept: list,
                   outputs: list[PoseOutput]) -> None:
    objects, img, cats, intr = [], rgb, setup.categories, setup.intr
    for (c, score, _roi, m), (est, *_) in zip(kept, outputs):
        sRT, size = est.sRT, est.size
        corners = box_corners(size, sRT)[SIGN_BIT_ORDER]  # (8, 3) camera frame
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
    base = setup.out / f.name
    doc = {"frame": f.name, "color": str(f.color), "depth": str(f.depth), "intrinsics": list(intr.K),
           "objects": objects}
    atomic_write_text(Path(f"{base}_poses.json"), json.dumps(doc, indent=1) + "\n")
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    atomic_write(Path(f"{base}_poses.png"), lambda p: p.write_bytes(buf.tobytes()))
    result = frame_result(str(setup.root / f.name), _ground_truth(setup.root / f.name, setup.models),
                          [k[0] for k in kept], [k[2] for k in kept], [k[1] for k in kept],
                          [o.estimate for o in outputs])
    write_results(setup.out / "results" / f"{f.name.replace('/', '_')}.pkl", result)
    summary.frames += 1


def _ground_truth(prefix: Path, models: dict) -> dict:
    """gt_* of the NOCS results layout from a _label.pkl beside the frame (empty without one)."""
    from datagen.nocs_io import read_label

    lab_path = Path(f"{prefix}_label.pkl")
    if not lab_path.is_file():
        return no_ground_truth()
    return label_ground_truth(read_label(lab_path), models, size_from_label=True)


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
