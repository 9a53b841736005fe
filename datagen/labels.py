"""A frame's ground truth from its exact scene: ``_label.pkl`` (SPD's keys), ``_gt_info.json``, ``_meta.txt``.

Pose convention of ``_label.pkl`` (SPD's, so that every SPD-family loader reads it as it reads
the labels SPD's preprocessing makes from CAMERA25 / REAL275):

- For every category but the mug, ``scales`` s, ``rotations`` R and ``translations`` t are the
  pose of the plain NOCS model: p_cam = s R p_nocs + t; ``poses`` = [sR | t] (4 x 4).
- Mugs are labelled in SPD's mug frame, whose origin is on the body's symmetry axis: with the
  model's (T0, s0) of ``obj_models/mug_meta.pkl`` (p_mug = s0 (p_nocs + T0)),
  ``scales`` = s / s0, ``translations`` = t - s R T0, ``poses`` = [(s / s0) R | t - s R T0],
  ``rotations`` = R. So p_cam = scales * R p_mug + translations for mugs as well.
- ``_coord.png``, ``_meta.txt``, ``_nocs.npy`` and ``_gt_info.json`` stay in the plain NOCS frame,
  as in CAMERA; a loader moves only the NOCS coordinates of mugs (nocs <- s0 (nocs + T0)) and takes
  the label as stored. ``_gt_info.json`` also keeps the plain pose (``cam_T_obj``) of each object.

SPD's rules, as SPD applies them: an instance with fewer than 64 pixels of valid depth is left out
of the label (kept in _meta.txt and _gt_info.json with ``in_label: false``); a frame where an
instance box is wider than 600 or taller than 440 px (scaled to the image size) is flagged
``spd_valid: false`` in the label and _gt_info.json.

Units: metres; boxes [y1, x1, y2, x2] with y2, x2 exclusive; ``size`` = 2 max |p| per axis in NOCS
units, for mugs in the mug frame (of the obj_models points), which SPD's evaluation pairs with ``poses``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.scene import SPD_MIN_PIXELS, Intrinsics, Layout, View, cam_T_obj, spd_box_limits

LABEL_KEYS = ("instance_ids", "class_ids", "bboxes", "scales", "rotations", "translations", "model_list",
              "handle_visibility", "size", "poses")


def spd_mug_pose(s: float, R: np.ndarray, t: np.ndarray, T0, s0: float) -> tuple[float, np.ndarray]:
    """The pose of a mug's plain NOCS model (s, R, t) in SPD's mug frame: (s / s0, t - s R T0)."""
    T0 = np.asarray(T0, dtype=np.float64).reshape(3)
    if not s0 > 0:
        raise ValueError(f"mug s0 must be positive, got {s0}")
    return s / float(s0), np.asarray(t, dtype=np.float64) - s * np.asarray(R, dtype=np.float64) @ T0


def to_mug_frame(nocs: np.ndarray, T0, s0: float) -> np.ndarray:
    """Plain NOCS coordinates (..., 3) of a mug -> SPD's mug frame, s0 (nocs + T0) (the loader's move)."""
    return (float(s0) * (np.asarray(nocs) + np.asarray(T0, dtype=np.float64).reshape(3))).astype(np.float32)


def bbox_spd(mask: np.ndarray) -> list[int]:
    """SPD's box of a boolean mask: [y1, x1, y2, x2] with y2 and x2 exclusive."""
    rows = np.flatnonzero(mask.any(1))
    cols = np.flatnonzero(mask.any(0))
    return [int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1]


@dataclass
class FrameLabels:
    label: dict  # _label.pkl
    gt_info: dict  # _gt_info.json
    meta: list[tuple[int, int, str, str]]  # _meta.txt lines
    nocs_float: np.ndarray | None  # (H, W, 3) float32 plain NOCS, NaN off-instance (when asked)


def make_labels(frame: str, intr: Intrinsics, layout: Layout, view: View, inst: np.ndarray, px_all: dict,
                bbox_all: dict, handle: np.ndarray, depth_mm: np.ndarray, depth_exact: np.ndarray, metas: dict,
                sizes: dict, handle_min_pixels: int, float_nocs: bool, background: str | None) -> FrameLabels:
    """The labels of one rendered frame.

    frame: its name (``<split>/<scene>/<frame>``); inst (H, W) int instance ids (0 = none);
    px_all / bbox_all: per instance id, unoccluded pixel count and box (renderer); handle (H, W)
    bool mug-handle pixels; depth_mm (H, W) uint16 as written; depth_exact (H, W) float metres;
    metas: model_id -> InstanceMeta (mug_T0, mug_s0); sizes: model_id -> (3,) NOCS extent.
    """
    if inst.shape != depth_mm.shape or inst.shape != depth_exact.shape:
        raise ValueError(f"inst, depth_mm and depth_exact must share (H, W), got {inst.shape}, "
                         f"{depth_mm.shape}, {depth_exact.shape}")
    max_w, max_h = spd_box_limits(intr.width, intr.height)
    lab: dict[str, list] = {k: [] for k in LABEL_KEYS}
    objects_info, meta, reasons = [], [], []
    nocs_float = np.full((*inst.shape, 3), np.nan, dtype=np.float32) if float_nocs else None
    if nocs_float is not None:
        v, u = np.mgrid[0:inst.shape[0], 0:inst.shape[1]]
    has_depth = depth_mm > 0
    for obj in layout.objects:
        m = inst == obj.inst_id
        px_visib = int(m.sum())
        px_valid = int((m & has_depth).sum())
        px_all_n = int(px_all.get(obj.inst_id, 0))
        info = {"inst_id": obj.inst_id, "class_id": obj.class_id, "model_id": obj.model_id,
                "category": obj.category, "rest": obj.rest, "px_count_all": px_all_n,
                "px_count_visib": px_visib, "px_count_valid": px_valid,
                "visib_fract": round(px_visib / px_all_n, 6) if px_all_n > 0 else 0.0,
                "bbox_obj": list(bbox_all.get(obj.inst_id, (-1, -1, -1, -1))),
                "bbox_visib": [-1, -1, -1, -1], "in_label": False}
        if px_visib:
            y1, x1, y2, x2 = bbox_spd(m)
            info["bbox_visib"] = [x1, y1, x2 - x1, y2 - y1]
            meta.append((obj.inst_id, obj.class_id, obj.synset, obj.model_id))
        if obj.class_id > 0 and px_visib:
            if x2 - x1 > max_w or y2 - y1 > max_h:
                reasons.append(f"box of instance {obj.inst_id} is {x2 - x1} x {y2 - y1} px "
                               f"(SPD limit {max_w:.0f} x {max_h:.0f})")
            s, R, t = cam_T_obj(view, obj)
            plain = np.eye(4)
            plain[:3, :3], plain[:3, 3] = s * R, t
            info["cam_T_obj"] = [[round(float(x), 9) for x in row] for row in plain]
            s_lab, t_lab = s, t
            if obj.category == "mug":
                hp = int((handle & m).sum())
                info["handle_px"] = hp
                info["handle_visible"] = hp >= handle_min_pixels
                mm = metas[obj.model_id]
                s_lab, t_lab = spd_mug_pose(s, R, t, mm.mug_T0, mm.mug_s0)
            if px_valid >= SPD_MIN_PIXELS:
                info["in_label"] = True
                lab["instance_ids"].append(obj.inst_id)
                lab["class_ids"].append(obj.class_id)
                lab["bboxes"].append([y1, x1, y2, x2])
                lab["scales"].append(s_lab)
                lab["rotations"].append(R)
                lab["translations"].append(t_lab)
                lab["model_list"].append(obj.model_id)
                lab["handle_visibility"].append(int(info.get("handle_visible", True)))
                lab["size"].append(sizes[obj.model_id])
                pose = np.eye(4)
                pose[:3, :3], pose[:3, 3] = s_lab * R, t_lab
                lab["poses"].append(pose)
            if nocs_float is not None:
                z = depth_exact[m].astype(np.float64)
                p = np.stack([(u[m] - intr.cx) * z / intr.fx, (v[m] - intr.cy) * z / intr.fy, z], 1)
                nocs_float[m] = ((p - t) @ R / s).astype(np.float32)  # plain NOCS frame
        objects_info.append(info)
    if not lab["instance_ids"]:
        reasons.append("no instance with 64 valid depth pixels")
    n = len(lab["instance_ids"])
    label = {
        "instance_ids": [int(i) for i in lab["instance_ids"]],
        "class_ids": [int(c) for c in lab["class_ids"]],
        "bboxes": np.array(lab["bboxes"], dtype=np.int32).reshape(n, 4),
        "scales": np.array(lab["scales"], dtype=np.float32).reshape(n),
        "rotations": np.array(lab["rotations"], dtype=np.float32).reshape(n, 3, 3),
        "translations": np.array(lab["translations"], dtype=np.float32).reshape(n, 3),
        "model_list": [str(x) for x in lab["model_list"]],
        "handle_visibility": np.array(lab["handle_visibility"], dtype=np.int32).reshape(n),
        "size": np.array(lab["size"], dtype=np.float32).reshape(n, 3),
        "poses": np.array(lab["poses"], dtype=np.float32).reshape(n, 4, 4),
        "spd_valid": not reasons,
    }
    gt_info = {"frame": frame, "layout": layout.index, "support": layout.support, "background": background,
               "spd_valid": not reasons, "spd_reasons": reasons, "layout_retries": layout.retries,
               "objects_skipped": layout.skipped, "view_retries": view.retries,
               "view_spd_boxes_ok": view.spd_boxes_ok, "objects": objects_info}
    return FrameLabels(label, gt_info, meta, nocs_float)
