"""Detector -> one detections file per frame in SPD's layout (what ``eval.masks: detections`` reads).

A file ``results_<split>_<scene>_<frame>.pkl`` (``pipelines.data.frames.detections_path``) is a pickled
dict (protocol 2): ``rois`` (N, 4) int32 [y1, x1, y2, x2] (y2, x2 exclusive), ``class_ids`` (N,)
int32 1..K, ``scores`` (N,) float32, ``masks`` (H, W, N) bool at the frame's size, and
``image_path`` (the frame prefix). Only detections with score >= ``detector.min_score`` are kept
there; COCO AP is computed on every detection above 0.05 (torchvision's threshold), as COCO does.

Each frame is scaled to the detector's input as in training; boxes are scaled back and mask
probabilities resized (bilinear) to the frame before the 0.5 threshold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from common.errors import UserError
from common.fileio import atomic_pickle, ensure_dir
from datagen.nocs_io import read_color, read_depth
from pipelines.config import DetectorConfig
from pipelines.data.frames import FrameSource, detections_path, spread_subset
from pipelines.detection.data import scale_image, to_tensor
from pipelines.detection.model import use_autocast
from pipelines.device import autocast_dtype


@dataclass
class FrameDetections:
    """All detections of one frame (score >= 0.05), at the frame's size."""

    prefix: str
    boxes: np.ndarray  # (N, 4) float x1, y1, x2, y2
    class_ids: np.ndarray  # (N,) 1..K
    scores: np.ndarray  # (N,)
    masks: np.ndarray  # (N, H, W) bool

    def spd(self, min_score: float) -> dict:
        """The SPD-layout dict of the detections with score >= min_score."""
        k = self.scores >= min_score
        x1, y1, x2, y2 = (self.boxes[k].T if k.any() else np.zeros((4, 0)))
        H, W = self.masks.shape[1:]
        rois = np.stack([np.floor(y1), np.floor(x1), np.ceil(y2), np.ceil(x2)], 1) if k.any() else np.zeros((0, 4))
        rois = np.clip(rois, 0, [H, W, H, W]).astype(np.int32)
        return {"rois": rois, "class_ids": self.class_ids[k].astype(np.int32),
                "scores": self.scores[k].astype(np.float32),
                "masks": np.ascontiguousarray(self.masks[k].transpose(1, 2, 0)), "image_path": self.prefix}


@dataclass
class DetectSummary:
    frames: list[FrameDetections] = field(default_factory=list)
    written: int = 0
    seconds: float = 0.0


@torch.inference_mode()
def detect_images(net: torch.nn.Module, dc: DetectorConfig, images: list[np.ndarray], prefixes: list[str]
                  ) -> list[FrameDetections]:
    """Detections of a batch of (H, W, 3) uint8 RGB frames."""
    device = next(net.parameters()).device
    use_autocast(net, autocast_dtype(dc.precision, device), device.type)
    scaled = [scale_image(rgb, dc) for rgb in images]
    outs = net([to_tensor(img).to(device) for img, _ in scaled])
    found = []
    for rgb, (_, f), out, prefix in zip(images, scaled, outs, prefixes):
        H, W = rgb.shape[:2]
        probs = out["masks"].float()  # (N, 1, h, w)
        if len(probs):
            probs = F.interpolate(probs, size=(H, W), mode="bilinear", align_corners=False)
        masks = (probs[:, 0] > 0.5).cpu().numpy() if len(probs) else np.zeros((0, H, W), bool)
        found.append(FrameDetections(prefix, out["boxes"].float().cpu().numpy().reshape(-1, 4) / f,
                                     out["labels"].cpu().numpy().astype(np.int64),
                                     out["scores"].float().cpu().numpy(), masks))
    return found


def detect_source(detector, source: FrameSource, out_dir: str | Path | None = None,
                  max_frames: int | None = None, batch_size: int = 2, progress: bool = True,
                  keep: bool = True) -> DetectSummary:
    """Runs a detector (``train.open_detector``) over (a spread subset of) a split; writes SPD-layout files
    into ``out_dir``.

    keep: also return every frame's detections (COCO AP needs them; a large split may not).
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    t0 = time.perf_counter()
    dc = detector.dc
    out = ensure_dir(out_dir) if out_dir is not None else None
    summary = DetectSummary()
    idx = spread_subset(len(source.prefixes), max_frames)
    for b0 in tqdm(range(0, len(idx), batch_size), desc="detect", unit="batch", disable=not progress, leave=False):
        prefixes = [source.prefixes[int(i)] for i in idx[b0 : b0 + batch_size]]
        images, depths = [], []
        for p in prefixes:
            images.append(read_color(f"{source.root / p}_color.png"))  # UserError names a missing image
            if detector.needs_depth:
                depths.append(read_depth(f"{source.root / p}_depth.png").astype(np.float32) / 1000.0)
        found = detector.detect(images, depths, source.K, [str(source.root / p) for p in prefixes])
        for p, det in zip(prefixes, found):
            if out is not None:
                atomic_pickle(detections_path(out, p), det.spd(dc.min_score))
                summary.written += 1
            if keep:
                summary.frames.append(det)
    summary.seconds = time.perf_counter() - t0
    return summary


def check_detections_folder(folder: str | Path, source: FrameSource, max_frames: int | None = None) -> None:
    """Every frame the pose evaluation will read must have its detections file: one line naming the first missing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"detections folder not found: {folder} (write it with: pipeline detect --config FILE "
                        f"--out {folder})")
    idx = spread_subset(len(source.prefixes), max_frames)
    missing = [detections_path(folder, source.prefixes[int(i)]) for i in idx]
    missing = [p for p in missing if not p.is_file()]
    if missing:
        raise UserError(f"detections folder {folder} lacks {len(missing)} of {len(idx)} frames of {source.name}, "
                        f"first {missing[0].name}")
