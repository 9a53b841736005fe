"""NOCS-layout frames -> instance-segmentation targets for Mask R-CNN.

Instances of a frame: the ids of ``_mask.png`` (255 = background) whose ``_meta.txt`` class id is
1..K (the category set's); distractors (class 0) and the room are background. Boxes come from the masks. This reads
CAMERA25 / REAL275 frames as well as rendered ones (no label file is needed).

Training images are scaled to the detector's input size (``model.input_scale``: INTER_AREA for
colour, nearest for the masks), colour-jittered as the pose network's crops are, and flipped left
to right with probability 1/2 when ``flip``. Each sample draws from
``np.random.default_rng((seed, epoch, index))``, whatever the number of workers.
Boxes are torchvision's (x1, y1, x2, y2), x2 and y2 exclusive pixel edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from common.errors import UserError
from datagen.categories import NOCS
from datagen.nocs_io import read_color, read_mask, read_meta
from pipelines.config import DetectorConfig
from pipelines.data.frames import FrameSource
from pipelines.data.samples import color_jitter
from pipelines.detection.model import input_scale

FRAME_FILES = ("color.png", "mask.png", "meta.txt")


@dataclass
class Instances:
    """The category instances of one frame."""

    ids: np.ndarray  # (K,) instance ids of _mask.png
    class_ids: np.ndarray  # (K,) 1..n_classes
    masks: np.ndarray  # (K, H, W) bool


def frame_instances(prefix: str, n_classes: int = len(NOCS)) -> Instances:
    """The category instances of the frame at ``prefix`` (from _mask.png and _meta.txt), by instance id."""
    mask = read_mask(prefix + "_mask.png")
    classes = {m.inst_id: m.class_id for m in read_meta(prefix + "_meta.txt")}
    ids = [i for i in np.unique(mask).tolist() if i != 255 and 1 <= classes.get(i, 0) <= n_classes]
    masks = np.stack([mask == i for i in ids]) if ids else np.zeros((0, *mask.shape), bool)
    return Instances(np.asarray(ids, np.int64), np.asarray([classes[i] for i in ids], np.int64), masks)


def masks_to_boxes(masks: np.ndarray) -> np.ndarray:
    """(K, 4) float32 boxes (x1, y1, x2, y2), x2 / y2 exclusive, of (K, H, W) bool masks (none empty)."""
    out = np.zeros((len(masks), 4), np.float32)
    for k, m in enumerate(masks):
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        out[k] = (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
    return out


def scale_image(rgb: np.ndarray, cfg: DetectorConfig) -> tuple[np.ndarray, float]:
    """The frame as the network sees it: (h, w, 3) uint8 scaled by ``input_scale``, and the factor."""
    H, W = rgb.shape[:2]
    f = input_scale(H, W, cfg)
    if f == 1.0:
        return rgb, f
    size = (max(1, round(W * f)), max(1, round(H * f)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA), f


def to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32 in [0, 1] (Mask R-CNN normalises inside)."""
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float().div_(255.0)


def check_frames(source: FrameSource, what: str) -> None:
    """Every listed frame must have colour, mask and meta files: one line naming the first that lacks one."""
    missing = [(p, s) for p in source.prefixes for s in FRAME_FILES if not Path(f"{source.root / p}_{s}").is_file()]
    if missing:
        p, s = missing[0]
        frames = len({m[0] for m in missing})
        raise UserError(f"{what}: {frames} of {len(source.prefixes)} frames of {source.name} lack files, "
                        f"first {source.root / p}_{s} (the detector needs _color.png, _mask.png and _meta.txt)")


class DetectionDataset(torch.utils.data.Dataset):
    """(image (3, h, w) float, target {boxes, labels, masks}) of the listed frames, augmented."""

    def __init__(self, sources: list[FrameSource], cfg: DetectorConfig, seed: int = 0, length: int | None = None,
                 augment: bool = True):
        self.items = [(s, p) for s in sources for p in s.prefixes]
        if not self.items:
            raise UserError("the detector has no training frames")
        self.cfg, self.seed, self.epoch, self.augment = cfg, seed, 0, augment
        self.length = length or len(self.items)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int):
        rng = np.random.default_rng((self.seed, self.epoch, index))
        source, prefix = self.items[index % len(self.items)] if self.length == len(self.items) else \
            self.items[int(rng.integers(len(self.items)))]
        base = str(source.root / prefix)
        try:
            rgb = read_color(base + "_color.png")
            inst = frame_instances(base, len(source.categories))
        except (UserError, OSError, ValueError):
            return None
        img, f = scale_image(rgb, self.cfg)
        h, w = img.shape[:2]
        masks = inst.masks
        if f != 1.0 and len(masks):
            masks = np.stack([cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) for m in masks])
            masks = masks.astype(bool)
        keep = masks.reshape(len(masks), -1).any(1) if len(masks) else np.zeros(0, bool)
        masks, labels = masks[keep], inst.class_ids[keep]
        if self.augment:
            img = color_jitter(img, rng)
            if self.cfg.flip and rng.random() < 0.5:
                img, masks = img[:, ::-1], masks[:, :, ::-1]
        target = {"boxes": torch.from_numpy(masks_to_boxes(masks)).reshape(-1, 4),
                  "labels": torch.from_numpy(labels.astype(np.int64)),
                  "masks": torch.from_numpy(np.ascontiguousarray(masks, dtype=np.uint8)).reshape(-1, h, w)}
        return to_tensor(img), target


def collate(batch: list) -> tuple[list, list, int]:
    """Lists of images and targets (Mask R-CNN takes lists), and how many frames failed to load."""
    good = [b for b in batch if b is not None]
    return [b[0] for b in good], [b[1] for b in good], len(batch) - len(good)
