"""3D boxes drawn on images: ground truth in green, predictions in red (the papers' figures).

A box is the 8 corners of +-size/2 (NOCS units) mapped by cam_T_obj = [sR | t] into the OpenCV
camera frame (metres) and projected with the pinhole intrinsics (fx, fy, cx, cy).
"""

from __future__ import annotations

import cv2
import numpy as np

GREEN = (0, 200, 0)
RED = (230, 30, 30)
# corner index bits: (x, y, z) signs; edges join corners that differ in one bit
_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]


def box_corners(sRT: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(8, 3) camera-frame corners of the box of ``size`` (3,) posed by ``sRT`` (4, 4)."""
    sRT, size = np.asarray(sRT, np.float64), np.asarray(size, np.float64)
    if sRT.shape != (4, 4) or size.shape != (3,):
        raise ValueError(f"expected sRT (4, 4) and size (3,), got {sRT.shape} and {size.shape}")
    local = _SIGNS * size / 2
    return local @ sRT[:3, :3].T + sRT[:3, 3]


def project(points: np.ndarray, K: tuple[float, float, float, float]) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of camera-frame points (N, 3) with z > 0."""
    fx, fy, cx, cy = K
    z = np.maximum(points[:, 2], 1e-6)
    return np.stack([points[:, 0] * fx / z + cx, points[:, 1] * fy / z + cy], axis=1)


def draw_box(rgb: np.ndarray, sRT: np.ndarray, size: np.ndarray, K, color, thickness: int = 2) -> np.ndarray:
    """Draws one 3D box (and its y axis, the object's up) on a copy of ``rgb`` (H, W, 3) uint8 RGB."""
    img = np.ascontiguousarray(rgb.copy())
    corners = box_corners(sRT, size)
    if np.any(corners[:, 2] <= 0):
        return img
    uv = np.round(project(corners, K)).astype(np.int32)
    for i, j in _EDGES:
        cv2.line(img, tuple(int(x) for x in uv[i]), tuple(int(x) for x in uv[j]), color, thickness, cv2.LINE_AA)
    centre = np.asarray(sRT, np.float64)[:3, 3]
    up = centre + np.asarray(sRT, np.float64)[:3, 1] * size[1] / 2
    c, u = np.round(project(np.stack([centre, up]), K)).astype(np.int32)
    cv2.arrowedLine(img, tuple(int(x) for x in c), tuple(int(x) for x in u), color, 1, cv2.LINE_AA, tipLength=0.2)
    return img


def draw_results(rgb: np.ndarray, result: dict, K) -> np.ndarray:
    """GT boxes (green) and predicted boxes (red) of one results dict (NOCS layout) on the image."""
    img = rgb
    for sRT, size in zip(result["gt_RTs"], result["gt_scales"]):
        img = draw_box(img, sRT, size, K, GREEN)
    for sRT, size in zip(result["pred_RTs"], result["pred_scales"]):
        img = draw_box(img, sRT, size, K, RED)
    return img
