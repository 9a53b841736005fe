"""A dataset's frames -> per-image results in the NOCS layout, and the reconstruction Chamfer table.

For every evaluation frame, every ground-truth instance with enough valid pixels is cropped with
its ground-truth mask (the SPD recipe, no augmentation), or every detection with its detected mask,
and goes through the per-frame path of ``pipelines.pose.frame_poses`` (the network, Umeyama + RANSAC,
the depth stages the config asks for); the size is 2 max |p| per axis of the reconstructed model.

Frames: predictions live in the prior's frame, so mugs are in SPD's mug frame; so are the mug
labels (SPD's convention, datagen/labels.py), which are written beside them as stored, with the
size of the GT model points (2 max |p| per axis, mugs in the mug frame).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pipelines.data.datasets import EvalDataset
from pipelines.data.frames import Frame, FrameSource, detections_path, read_detections
from pipelines.data.samples import crop_inputs
from pipelines.device import intra_op_threads
from pipelines.evaluation.chamfer import chamfer_distance
from pipelines.evaluation.results import frame_result, label_ground_truth, write_results
from pipelines.evaluation.summary import TURNED_DEG, PredictionSummary
from pipelines.pose.depth_stages import resolve_workers
from pipelines.pose.frame_poses import FramePoser, PoseContext, PoseOutput


@torch.inference_mode()
def predict_dataset(net: torch.nn.Module, source: FrameSource, priors: np.ndarray, img_size: int, n_pts: int,
                    max_frames: int | None = None, batch_size: int = 16, seed: int = 0,
                    results_dir: str | Path | None = None, progress: bool = True,
                    detections: str | Path | None = None, scale_check: bool = False,
                    size_range: np.ndarray | None = None, refine: bool = False,
                    spans: Sequence[float] | None = None, pose_workers: int | str = 0,
                    threads: int = 0, support: bool = True, reject_frayed: bool = False) -> PredictionSummary:
    """Runs the network over the frames of ``source``; writes one results pickle per frame if asked.

    Instances come from the ground-truth masks, or, with ``detections`` (a folder of Mask R-CNN
    results in SPD's layout), from the detected masks, classes and scores (the paper's setting;
    no reconstruction Chamfer then, as detections have no GT model). ``scale_check`` checks each
    Umeyama scale against the frame's depth (``pipelines.pose.scale_check``; not in the paper), within
    the category sizes of ``size_range`` (K, 2) where given (``pipelines.data.size_prior``). ``refine``
    then refines each pose against the frame's depth (``pipelines.pose.refine``; not in the paper), the heading
    search of each category reaching its ``spans`` degrees, and with ``support`` also from the frame's support
    plane (``pipelines.pose.support``). ``reject_frayed``: each mask's frayed edge is left out of the network's
    points (``pipelines.data.frayed``). Categories are the source's.
    ``pose_workers``: processes for the scale check and refinement (``depth_stages.resolve_workers``; the same
    results with any number). ``threads``: torch's intra-op threads meanwhile (0: as they are).
    """
    t0 = time.perf_counter()
    net.eval()
    ds = EvalDataset(source, priors, img_size, n_pts, max_frames, gt_samples=detections is None,
                     reject_frayed=reject_frayed)
    rng = np.random.default_rng(seed)
    summary = PredictionSummary(results=[], chamfer={c: [] for c in source.categories.names})
    out_dir = Path(results_dir) if results_dir is not None else None
    context = PoseContext(net, source.categories, batch_size=batch_size, scale_check=scale_check,
                          size_range=size_range, refine=refine, spans=None if spans is None else tuple(spans),
                          support=support)
    workers = resolve_workers(pose_workers, len(ds)) if context.uses_depth else 0
    with intra_op_threads(threads), FramePoser(context, rng, workers) as poser:  # here or in workers, in order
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
                    item["data"], source.prefixes[item["frame"]], source, priors, img_size, n_pts, detections,
                    reject_frayed)
            poser.submit(samples, item["data"].depth, source.K,
                         partial(_count_frame, summary, item, source, samples, pred_cls, pred_boxes, scores, out_dir,
                                 refine))
    summary.seconds = time.perf_counter() - t0
    return summary


def _count_frame(summary: PredictionSummary, item: dict, source: FrameSource, samples: list[dict],
                 pred_cls: np.ndarray, pred_boxes: np.ndarray, scores: np.ndarray, out_dir: Path | None,
                 refine: bool, outputs: list[PoseOutput]) -> None:
    """A frame's results dict from its final poses, into the summary (and its pickle into ``out_dir``); with
    ``refine`` also the one of its poses before the refinement (``summary.unrefined``)."""
    for smp, (est, model, corrected, turned, _) in zip(samples, outputs):
        summary.pose_failures += int(not est.ok)
        summary.scales_corrected += int(corrected)
        summary.poses_turned += int(turned > TURNED_DEG)
        if "model" in smp:
            name = source.categories.names[int(smp["cat_id"])]
            summary.chamfer.setdefault(name, []).append(chamfer_distance(model, smp["model"]))
    truth = label_ground_truth(item["label"], source.models)
    result = frame_result(item["prefix"], truth, pred_cls, pred_boxes, scores, [o.estimate for o in outputs])
    summary.results.append(result)
    if refine:
        summary.unrefined.append(frame_result(item["prefix"], truth, pred_cls, pred_boxes, scores,
                                              [o.unrefined for o in outputs]))
    summary.frames += 1
    summary.instances += len(pred_cls)
    if out_dir is not None:
        name = source.prefixes[item["frame"]].replace("/", "_")
        write_results(out_dir / f"{name}.pkl", result)


def _detection_samples(frame: Frame, prefix: str, source: FrameSource, priors: np.ndarray, img_size: int,
                       n_pts: int, folder: str | Path,
                       reject_frayed: bool = False) -> tuple[list[dict], np.ndarray, np.ndarray, np.ndarray]:
    """Network inputs of every usable detection of a decoded frame, with their classes, boxes and scores."""
    det = read_detections(detections_path(folder, prefix))
    samples, cls, boxes, scores = [], [], [], []
    masks = np.asarray(det["masks"])
    for k, class_id in enumerate(np.asarray(det["class_ids"]).reshape(-1)):
        if not 1 <= int(class_id) <= len(source.categories):
            continue
        smp = crop_inputs(frame.rgb, frame.depth, masks[:, :, k].astype(bool), np.asarray(det["rois"][k]),
                          source.K, img_size, n_pts, None, False, reject_frayed)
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
