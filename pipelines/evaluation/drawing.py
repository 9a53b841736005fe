"""3D boxes drawn on images: ground truth in green, predictions in red (the papers' figures).

A box is the 8 corners of +-size/2 (NOCS units) mapped by cam_T_obj = [sR | t] into the OpenCV
camera frame (metres; ``pipelines.pose.geometry.box_corners``) and projected with the pinhole intrinsics
(fx, fy, cx, cy).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from datagen.categories import NOCS
from pipelines.pose.geometry import SIGN_BIT_EDGES, SIGN_BIT_ORDER, box_corners

GREEN = (0, 200, 0)
RED = (230, 30, 30)


def project(points: np.ndarray, K: tuple[float, float, float, float]) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of camera-frame points (N, 3) with z > 0."""
    fx, fy, cx, cy = K
    z = np.maximum(points[:, 2], 1e-6)
    return np.stack([points[:, 0] * fx / z + cx, points[:, 1] * fy / z + cy], axis=1)


def draw_box(rgb: np.ndarray, sRT: np.ndarray, size: np.ndarray, K, color, thickness: int = 2) -> np.ndarray:
    """Draws one 3D box (and its y axis, the object's up) on a copy of ``rgb`` (H, W, 3) uint8 RGB."""
    img = np.ascontiguousarray(rgb.copy())
    corners = box_corners(size, sRT)[SIGN_BIT_ORDER]
    if np.any(corners[:, 2] <= 0):
        return img
    uv = np.round(project(corners, K)).astype(np.int32)
    for i, j in SIGN_BIT_EDGES:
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


# one colour per category (bottle, bowl, camera, can, laptop, mug, then the further ones of a larger set), RGB
CATEGORY_COLORS = ((230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
                   (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (170, 110, 40))


def category_color(c: int) -> tuple[int, int, int]:
    """The colour of 0-based category index ``c`` (cycling past the table)."""
    return CATEGORY_COLORS[c % len(CATEGORY_COLORS)]


def draw_detections(rgb: np.ndarray, det: dict, alpha: float = 0.45, names: Sequence[str] = NOCS.names
                    ) -> np.ndarray:
    """Detected masks (SPD layout: masks (H, W, N), class_ids 1..K of ``names``, scores, rois) on a copy of
    ``rgb``: a tinted mask and its outline in the category's colour, and "category score" at the box's corner."""
    img = np.ascontiguousarray(rgb.copy())
    masks = np.asarray(det["masks"], dtype=bool)
    if masks.ndim != 3 or masks.shape[:2] != img.shape[:2]:
        raise ValueError(f"masks must be (H, W, N) with (H, W) = {img.shape[:2]}, got {masks.shape}")
    order = np.argsort(np.asarray(det["scores"]))  # the best drawn last, on top
    for k in order:
        c = int(np.asarray(det["class_ids"]).reshape(-1)[k])
        if not 1 <= c <= len(names):
            continue
        color = np.array(category_color(c - 1), np.float32)
        m = masks[:, :, k]
        img[m] = (img[m] * (1 - alpha) + color * alpha).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, tuple(int(x) for x in color), 1, cv2.LINE_AA)
        y1, x1 = (int(v) for v in np.asarray(det["rois"][k])[:2])
        text = f"{names[c - 1]} {float(np.asarray(det['scores']).reshape(-1)[k]):.2f}"
        org = (max(x1, 0), max(y1 - 3, 10))
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.4, tuple(int(x) for x in color), 1, cv2.LINE_AA)
    return img


def draw_pose(rgb: np.ndarray, sRT: np.ndarray, size: np.ndarray, K, color, label: str = "",
              thickness: int = 2) -> np.ndarray:
    """One object's 3D box in ``color``, its axes from the centre (x red, y green, z blue, half the box
    long) and ``label`` beside the box, on a copy of ``rgb`` (H, W, 3) uint8 RGB."""
    img = draw_box(rgb, sRT, size, K, color, thickness)
    sRT, size = np.asarray(sRT, np.float64), np.asarray(size, np.float64)
    corners = box_corners(size, sRT)[SIGN_BIT_ORDER]
    if np.any(corners[:, 2] <= 0):
        return img
    centre = sRT[:3, 3]
    ends = centre + (sRT[:3, :3] * (size / 2)).T  # (3, 3): the end of each axis
    uv = np.round(project(np.vstack([centre, ends]), K)).astype(np.int32)
    for end, axis_color in zip(uv[1:], ((255, 0, 0), (0, 200, 0), (0, 80, 255))):
        cv2.line(img, tuple(int(x) for x in uv[0]), tuple(int(x) for x in end), axis_color, thickness, cv2.LINE_AA)
    if label:
        box = np.round(project(corners, K)).astype(np.int32)
        org = (int(box[:, 0].min()), max(int(box[:, 1].min()) - 4, 10))
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
    return img
