"""Model + frames -> per-image results in the NOCS layout, and the reconstruction Chamfer table.

For every evaluation frame, every ground-truth instance with enough valid pixels is cropped with
its ground-truth mask (the SPD recipe, no augmentation), the network predicts the assignment and
deformation, and Umeyama + RANSAC fits cam_T_obj = [sR | t] from the NOCS estimate to the observed
points; the size is 2 max |p| per axis of the reconstructed model (prior + D).

Frames: predictions live in the prior's frame, so mugs are in SPD's mug frame; so are the mug
labels (SPD's convention, datagen/labels.py), which are written beside them as stored, with the
size of the GT model points (2 max |p| per axis, mugs in the mug frame).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from datagen.categories import NOCS, CategorySet
from pipelines.data.datasets import EvalDataset
from pipelines.data.frames import Frame, FrameSource, detections_path, read_detections
from pipelines.data.samples import crop_inputs
from pipelines.data.size_prior import model_size
from pipelines.evaluation.chamfer import chamfer_distance
from pipelines.evaluation.results import write_results
from pipelines.pose.depth_stages import DepthJob, DepthMM, DepthResult, DepthStages, resolve_workers, run_depth_stages
from pipelines.pose.refine import TURNED_DEG, rotation_change
from pipelines.pose.scale_check import FrameDepth
from pipelines.pose.umeyama_ransac import PoseEstimate, recover_pose


@dataclass
class PredictionSummary:
    results: list[dict]
    chamfer: dict[str, list[float]] = field(default_factory=dict)  # category name -> reconstruction CDs
    frames: int = 0
    skipped_frames: int = 0
    instances: int = 0
    pose_failures: int = 0
    scales_corrected: int = 0  # poses whose Umeyama scale the depth check changed
    poses_turned: int = 0  # poses the depth refinement turned by more than TURNED_DEG (the y axis: bottle, bowl, can)
    seconds: float = 0.0

    def chamfer_table(self) -> dict[str, float | None]:
        """Mean Chamfer distance per category (x 1e-3) and their mean over present categories."""
        out = {c: (float(np.mean(v)) * 1e3 if v else None) for c, v in self.chamfer.items()}
        present = [v for v in out.values() if v is not None]
        out["mean"] = float(np.mean(present)) if present else None
        return out


def gt_pose(label: dict, i: int, source: FrameSource) -> tuple[np.ndarray, np.ndarray]:
    """Instance i's ground truth in the prior's frame, as the label stores it: cam_T_obj (4, 4) and model size (3,)."""
    name = str(label["model_list"][i])
    s = float(np.asarray(label["scales"][i]).reshape(-1)[0])
    R = np.asarray(label["rotations"][i], dtype=np.float64)
    t = np.asarray(label["translations"][i], dtype=np.float64)
    sRT = np.eye(4)
    sRT[:3, :3], sRT[:3, 3] = s * R, t
    return sRT, model_size(np.asarray(source.models[name]))


class PoseOutput(NamedTuple):
    """One instance's pose, its reconstructed model (Nc, 3), whether the depth check changed its scale,
    and by how many degrees the depth refinement turned it (0 without refinement)."""

    estimate: PoseEstimate
    model: np.ndarray
    scale_corrected: bool
    turned_deg: float = 0.0


@contextlib.contextmanager
def intra_op_threads(n: int):
    """torch's intra-op threads set to ``n`` (0: left as they are) inside the block, then set back."""
    if n < 0:
        raise ValueError(f"threads must be >= 0, got {n}")
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n:
            torch.set_num_threads(before)


@dataclass
class StageTimes:
    """Seconds this process spent in the pose network and in the pose stages after it (Umeyama + RANSAC, and the
    scale check and refinement where they run here, or the wait for them where workers run them)."""

    network: float = 0.0
    umeyama: float = 0.0


class NetworkEstimates(NamedTuple):
    """The network's outputs for a frame's I samples and Umeyama's poses from them: estimates (I,), NOCS
    estimates (I, N, 3), reconstructed models (I, Nc, 3)."""

    estimates: list[PoseEstimate]
    nocs: np.ndarray
    models: np.ndarray


@torch.inference_mode()
def network_estimates(net: torch.nn.Module, samples: list[dict], batch_size: int, rng: np.random.Generator,
                      times: StageTimes | None = None) -> NetworkEstimates:
    """The network in batches over the samples (rgb, points, choose, raw_choose, cat_id and prior: ``crop_inputs``
    + class and prior), then Umeyama + RANSAC of each (drawing from ``rng`` in sample order)."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    device = next(net.parameters()).device
    ests, nocs_all, models = [], [], []
    for b0 in range(0, len(samples), batch_size):
        chunk = samples[b0 : b0 + batch_size]
        t = time.perf_counter()
        batch = {k: torch.from_numpy(np.stack([s[k] for s in chunk])).to(device) for k in
                 ("rgb", "points", "choose", "cat_id", "prior")}
        out = net(batch["rgb"], batch["points"], batch["choose"], batch["cat_id"], batch["prior"])
        recon = batch["prior"] + out.deform  # (B, Nc, 3)
        model = recon.float().cpu().numpy()
        nocs = (torch.softmax(out.assign, dim=-1) @ recon).float().cpu().numpy()  # (B, N, 3)
        t1 = time.perf_counter()
        ests += [recover_pose(nocs[j], smp["points"], smp["raw_choose"], model[j], rng)  # draws: in order
                 for j, smp in enumerate(chunk)]
        nocs_all += list(nocs)
        models += list(model)
        if times is not None:
            times.network += t1 - t
            times.umeyama += time.perf_counter() - t1
    if not samples:
        return NetworkEstimates([], np.zeros((0, 0, 3), np.float32), np.zeros((0, 0, 3), np.float32))
    return NetworkEstimates(ests, np.stack(nocs_all), np.stack(models))


def _check_stages(depth: FrameDepth | DepthMM | None, refine: bool, spans: Sequence[float] | None,
                  categories: CategorySet) -> None:
    if refine and depth is None:
        raise ValueError("estimate_poses: refine needs the frame's depth")
    if spans is not None and len(spans) != len(categories):
        raise ValueError(f"estimate_poses: expected spans of the {len(categories)} categories, got {len(spans)}")


def depth_job(samples: list[dict], found: NetworkEstimates, depth: FrameDepth | DepthMM | None,
              size_range: np.ndarray | None = None, scale_check: bool = True, refine: bool = False,
              spans: Sequence[float] | None = None, categories: CategorySet = NOCS) -> DepthJob:
    """The depth stages' job of a frame's samples (``estimate_poses`` says which stages run); ``spans``: one per
    category of ``categories``, in its order (None: all headings)."""
    _check_stages(depth, refine, spans, categories)
    cats = [int(smp["cat_id"]) for smp in samples]
    return DepthJob(found.estimates, found.nocs, [smp["points"] for smp in samples],
                    [smp["raw_choose"] for smp in samples], cats, found.models, depth, size_range, scale_check,
                    refine, None if spans is None else [float(spans[c]) for c in cats])


def pose_outputs(found: NetworkEstimates, done: DepthResult, cat_ids: Sequence[int],
                 categories: CategorySet = NOCS) -> list[PoseOutput]:
    """Each sample's ``PoseOutput``: its final pose, model, whether the scale check changed the scale, and how far
    the refinement turned it."""
    folds = categories.folds()
    return [PoseOutput(final, m, checked.scale != est.scale, rotation_change(checked, final, folds=folds[int(c)]))
            for c, est, checked, final, m in zip(cat_ids, found.estimates, done.checked, done.final, found.models)]


def estimate_poses(net: torch.nn.Module, samples: list[dict], batch_size: int, rng: np.random.Generator,
                   times: StageTimes | None = None, depth: FrameDepth | None = None,
                   size_range: np.ndarray | None = None, scale_check: bool = True,
                   refine: bool = False, spans: Sequence[float] | None = None,
                   categories: CategorySet = NOCS) -> list[PoseOutput]:
    """The pose of each network-input sample, all stages in this process.

    A sample holds rgb, points, choose, raw_choose, cat_id and prior (``crop_inputs`` + class and prior).
    With ``depth`` (the samples' frame's depth and intrinsics): if ``scale_check``, each Umeyama scale
    is checked against the depth (``pipelines.pose.scale_check``), among the sizes ``size_range`` (K, 2)
    admits for the sample's category (``pipelines.data.size_prior``) where it is given; then if ``refine``,
    each pose is refined against the sample's points and the depth (``pipelines.pose.refine``), its heading
    search reaching ``spans[category]`` degrees (one per category of ``categories``, in its order; None: all
    headings).
    """
    _check_stages(depth, refine, spans, categories)  # before the network runs
    found = network_estimates(net, samples, batch_size, rng, times)
    t = time.perf_counter()
    job = depth_job(samples, found, depth, size_range, scale_check, refine, spans, categories)
    done = run_depth_stages(job)
    if times is not None:
        times.umeyama += time.perf_counter() - t
    return pose_outputs(found, done, job.cat_ids, categories)


@torch.inference_mode()
def predict(net: torch.nn.Module, source: FrameSource, priors: np.ndarray, img_size: int, n_pts: int,
            max_frames: int | None = None, batch_size: int = 16, seed: int = 0, results_dir: str | Path | None = None,
            progress: bool = True, detections: str | Path | None = None, scale_check: bool = False,
            size_range: np.ndarray | None = None, refine: bool = False,
            spans: Sequence[float] | None = None, pose_workers: int | str = 0,
            threads: int = 0) -> PredictionSummary:
    """Runs the network over the frames of ``source``; writes one results pickle per frame if asked.

    Instances come from the ground-truth masks, or, with ``detections`` (a folder of Mask R-CNN
    results in SPD's layout), from the detected masks, classes and scores (the paper's setting;
    no reconstruction Chamfer then, as detections have no GT model). ``scale_check`` checks each
    Umeyama scale against the frame's depth (``pipelines.pose.scale_check``; not in the paper), within
    the category sizes of ``size_range`` (K, 2) where given (``pipelines.data.size_prior``). ``refine``
    then refines each pose against the frame's depth (``pipelines.pose.refine``; not in the paper), the heading
    search of each category reaching its ``spans`` degrees (``estimate_poses``). Categories are the source's.
    ``pose_workers``: processes for the scale check and refinement (``depth_stages.resolve_workers``; the same
    results with any number). ``threads``: torch's intra-op threads meanwhile (0: as they are).
    """
    t0 = time.perf_counter()
    net.eval()
    ds = EvalDataset(source, priors, img_size, n_pts, max_frames, gt_samples=detections is None)
    rng = np.random.default_rng(seed)
    summary = PredictionSummary(results=[], chamfer={c: [] for c in source.categories.names})
    out_dir = Path(results_dir) if results_dir is not None else None
    workers = resolve_workers(pose_workers, len(ds)) if scale_check or refine else 0
    with intra_op_threads(threads), DepthStages(workers) as stages:  # depth stages in order, here or in workers
        for f in tqdm(range(len(ds)), desc="predict", unit="frame", disable=not progress, leave=False):
            item = ds[f]
            if item is None:
                summary.skipped_frames += 1
                continue
            lab, samples, kept = item["label"], item["samples"], item["kept"]
            pred_cls = np.asarray([lab["class_ids"][i] for i in kept], dtype=np.int64)
            pred_boxes = np.asarray([lab["bboxes"][i] for i in kept], dtype=np.int64).reshape(-1, 4)
            scores = np.ones(len(kept))
            if detections is not None:
                samples, pred_cls, pred_boxes, scores = _detection_samples(
                    item["data"], source.prefixes[item["frame"]], source, priors, img_size, n_pts, detections)
            depth = DepthMM(item["data"].depth, tuple(source.K)) if scale_check or refine else None
            found = network_estimates(net, samples, batch_size, rng)
            job = depth_job(samples, found, depth, size_range, scale_check, refine, spans, source.categories)
            stages.submit(job, partial(_finish_frame, summary, item, source, samples, job.cat_ids, found, pred_cls,
                                       pred_boxes, scores, out_dir))
    summary.seconds = time.perf_counter() - t0
    return summary


def _finish_frame(summary: PredictionSummary, item: dict, source: FrameSource, samples: list[dict],
                  cat_ids: Sequence[int], found: NetworkEstimates, pred_cls: np.ndarray, pred_boxes: np.ndarray,
                  scores: np.ndarray, out_dir: Path | None, done: DepthResult) -> None:
    """A frame's results dict from its final poses, into the summary (and its pickle into ``out_dir``)."""
    lab = item["label"]
    n_gt = len(lab["instance_ids"])
    gts = [gt_pose(lab, i, source) for i in range(n_gt)]
    pred_RTs, pred_scales = [], []
    outputs = pose_outputs(found, done, cat_ids, source.categories)
    for smp, c, (est, model, corrected, turned) in zip(samples, cat_ids, outputs):
        summary.pose_failures += int(not est.ok)
        summary.scales_corrected += int(corrected)
        summary.poses_turned += int(turned > TURNED_DEG)
        pred_RTs.append(est.sRT)
        pred_scales.append(est.size)
        if "model" in smp:
            name = source.categories.names[c]
            summary.chamfer.setdefault(name, []).append(chamfer_distance(model, smp["model"]))
    hv = lab.get("handle_visibility", np.ones(n_gt))
    result = {
        "image_path": item["prefix"],
        "gt_class_ids": np.asarray(lab["class_ids"], dtype=np.int64),
        "gt_bboxes": np.asarray(lab["bboxes"], dtype=np.int64).reshape(-1, 4),
        "gt_RTs": np.stack([g[0] for g in gts]) if gts else np.zeros((0, 4, 4)),
        "gt_scales": np.stack([g[1] for g in gts]) if gts else np.zeros((0, 3)),
        "gt_handle_visibility": np.asarray(hv, dtype=np.int64).reshape(-1),
        "pred_class_ids": pred_cls,
        "pred_bboxes": pred_boxes,
        "pred_scores": scores,
        "pred_RTs": np.stack(pred_RTs) if pred_RTs else np.zeros((0, 4, 4)),
        "pred_scales": np.stack(pred_scales) if pred_scales else np.zeros((0, 3)),
    }
    summary.results.append(result)
    summary.frames += 1
    summary.instances += len(pred_cls)
    if out_dir is not None:
        name = source.prefixes[item["frame"]].replace("/", "_")
        write_results(out_dir / f"{name}.pkl", result)


def _detection_samples(frame: Frame, prefix: str, source: FrameSource, priors: np.ndarray, img_size: int,
                       n_pts: int, folder: str | Path) -> tuple[list[dict], np.ndarray, np.ndarray, np.ndarray]:
    """Network inputs of every usable detection of a decoded frame, with their classes, boxes and scores."""
    det = read_detections(detections_path(folder, prefix))
    samples, cls, boxes, scores = [], [], [], []
    masks = np.asarray(det["masks"])
    for k, class_id in enumerate(np.asarray(det["class_ids"]).reshape(-1)):
        if not 1 <= int(class_id) <= len(source.categories):
            continue
        smp = crop_inputs(frame.rgb, frame.depth, masks[:, :, k].astype(bool), np.asarray(det["rois"][k]),
                          source.K, img_size, n_pts, None, False)
        if smp is None:
            continue
        cat = int(class_id) - 1
        smp.update({"cat_id": np.int64(cat), "prior": priors[cat].astype(np.float32)})
        samples.append(smp)
        cls.append(int(class_id))
        boxes.append(np.asarray(det["rois"][k], dtype=np.int64))
        scores.append(float(np.asarray(det["scores"]).reshape(-1)[k]))
    return (samples, np.asarray(cls, dtype=np.int64), np.asarray(boxes, dtype=np.int64).reshape(-1, 4),
            np.asarray(scores, dtype=np.float64))
