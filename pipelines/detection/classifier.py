"""The crop classifier of the depth detector: which category a depth segment is, or background.

Input of one segment (``segment_inputs``), from its square crop around the mask's box (a margin of
``MARGIN`` of the side, the image padded with zeros where the crop leaves it), resized to
``crop`` x ``crop`` pixels:

- channels (5, S, S): RGB in [0, 1] minus 0.5, the segment's mask, and the depth relative to the
  segment's median depth in units of ``DEPTH_UNIT`` metres, clipped to [-1, 1] (0 where no reading);
- geometry (``N_GEOMETRY``,): what the crop's scale hides, from the segment's points in the camera
  frame (metres): the log of its extents along its three principal axes, of its height above the
  support plane (top and median), of its area, and of its median depth, plus 1 where a support
  plane was found (else 0 and the heights are 0).

Network: four stride-2 conv blocks (BatchNorm, ReLU) from ``width`` to 4 x ``width`` channels, global
average pooling, the geometry through a small MLP, and a linear layer to ``num_classes`` (K + 1)
logits (0 = background). It runs in fp32 everywhere, so a run gives the same classifier on any
machine.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

from pipelines.detection.model import NUM_CLASSES  # one count of classes for both detectors
from pipelines.detection.segments import Plane

MARGIN = 0.15
DEPTH_UNIT = 0.1
N_CHANNELS = 5
N_GEOMETRY = 8


@dataclass
class SegmentInputs:
    """The classifier's inputs of N segments."""

    images: np.ndarray  # (N, 5, S, S) float32
    geometry: np.ndarray  # (N, N_GEOMETRY) float32


def crop_box(mask: np.ndarray) -> tuple[int, int, int]:
    """(x0, y0, side) of the square crop of a (H, W) bool mask: its box's centre, the longer side plus a margin."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    y1, y2, x1, x2 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    side = int(np.ceil(max(y2 - y1, x2 - x1) * (1 + 2 * MARGIN))) + 2
    return int((x1 + x2 - side) // 2), int((y1 + y2 - side) // 2), side


def _crop(img: np.ndarray, x0: int, y0: int, side: int) -> np.ndarray:
    """The side x side window of img at (x0, y0), zero outside the image."""
    H, W = img.shape[:2]
    out = np.zeros((side, side, *img.shape[2:]), img.dtype)
    ax0, ay0, ax1, ay1 = max(x0, 0), max(y0, 0), min(x0 + side, W), min(y0 + side, H)
    if ax1 > ax0 and ay1 > ay0:
        out[ay0 - y0 : ay1 - y0, ax0 - x0 : ax1 - x0] = img[ay0:ay1, ax0:ax1]
    return out


def geometry(points: np.ndarray, plane: Plane | None, area_m2: float) -> np.ndarray:
    """(N_GEOMETRY,) features of one segment's points (M, 3), metres; see the module doc."""
    c = points - points.mean(0)
    ev = np.linalg.eigvalsh(c.T @ c / max(len(points), 1))[::-1]  # descending
    extents = np.sqrt(12.0 * np.clip(ev, 0.0, None))  # the sides of a uniform box with these moments
    if plane is not None:
        h = plane.height(points)
        heights, flag = (float(np.percentile(h, 98)), float(np.median(h))), 1.0
    else:
        heights, flag = (0.0, 0.0), 0.0
    z = float(np.median(points[:, 2]))
    logs = np.log(np.array([*extents, *(max(v, 0.0) for v in heights), area_m2, z]) + 1e-3)
    return np.append(logs, flag).astype(np.float32)


def without_plane(geo: torch.Tensor) -> torch.Tensor:
    """Geometry (B, N_GEOMETRY) as ``geometry`` gives it where no support plane was found."""
    geo = geo.clone()
    geo[:, 3:5] = float(np.log(1e-3))
    geo[:, 7] = 0.0
    return geo


def segment_inputs(rgb: np.ndarray, depth: np.ndarray, K: tuple[float, float, float, float], masks: np.ndarray,
                   plane: Plane | None, crop: int) -> SegmentInputs:
    """The classifier's inputs of N masks (N, H, W) bool of one frame: rgb (H, W, 3) uint8, depth (H, W) metres."""
    masks = np.asarray(masks, bool)
    if masks.ndim != 3 or masks.shape[1:] != depth.shape or rgb.shape[:2] != depth.shape:
        raise ValueError(f"masks must be (N, H, W) at the frame's size {depth.shape}, got {masks.shape} "
                         f"(rgb {rgb.shape})")
    N = len(masks)
    images = np.zeros((N, N_CHANNELS, crop, crop), np.float32)
    geo = np.zeros((N, N_GEOMETRY), np.float32)
    if N == 0:
        return SegmentInputs(images, geo)
    fx, fy, cx, cy = K
    for k, m in enumerate(masks):
        x0, y0, side = crop_box(m)
        win = _crop(m, x0, y0, side)  # (side, side) bool: the mask inside its crop
        c_dep = _crop(depth, x0, y0, side)
        sel = win & (c_dep > 0)
        if not sel.any():
            continue
        z = c_dep[sel]
        z_med = float(np.median(z))
        c_rgb = cv2.resize(_crop(rgb, x0, y0, side), (crop, crop), interpolation=cv2.INTER_AREA)
        images[k, :3] = c_rgb.transpose(2, 0, 1).astype(np.float32) / 255.0 - 0.5
        images[k, 3] = cv2.resize(win.astype(np.uint8), (crop, crop), interpolation=cv2.INTER_NEAREST)
        c_dep = cv2.resize(c_dep, (crop, crop), interpolation=cv2.INTER_NEAREST)
        images[k, 4] = np.where(c_dep > 0, np.clip((c_dep - z_med) / DEPTH_UNIT, -1.0, 1.0), 0.0)
        v, u = np.nonzero(sel)
        p = np.stack([(u + x0 - cx) / fx * z, (v + y0 - cy) / fy * z, z], 1)  # (M, 3) camera frame
        if len(p) > 2000:  # the principal axes of a subsample are as good
            p = p[:: len(p) // 2000 + 1]
        geo[k] = geometry(p, plane, float(sel.sum()) * (z_med / fx) * (z_med / fy))
    return SegmentInputs(images, geo)


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 2, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CropClassifier(nn.Module):
    """Logits (B, num_classes) of crops (B, 5, S, S) and their geometry (B, N_GEOMETRY)."""

    def __init__(self, width: int = 32, num_classes: int = NUM_CLASSES):
        super().__init__()
        w = width
        self.features = nn.Sequential(_block(N_CHANNELS, w), _block(w, 2 * w), _block(2 * w, 4 * w),
                                      _block(4 * w, 4 * w), nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.geometry = nn.Sequential(nn.Linear(N_GEOMETRY, 32), nn.ReLU(inplace=True))
        self.head = nn.Sequential(nn.Dropout(0.2), nn.Linear(4 * w + 32, 128), nn.ReLU(inplace=True),
                                  nn.Linear(128, num_classes))

    def forward(self, images: torch.Tensor, geo: torch.Tensor) -> torch.Tensor:
        B, C, S, _ = images.shape
        if C != N_CHANNELS or geo.shape != (B, N_GEOMETRY):
            raise ValueError(f"expected images (B, {N_CHANNELS}, S, S) and geometry (B, {N_GEOMETRY}), "
                             f"got {tuple(images.shape)} and {tuple(geo.shape)}")
        return self.head(torch.cat([self.features(images), self.geometry(geo)], 1))  # (B, num_classes)
