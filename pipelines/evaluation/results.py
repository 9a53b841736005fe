"""Results dicts (the NOCS layout, one per image): their check, their pickles written and read.

A results file is a pickled dict (protocol 2, readable by the Python 2 NOCS tools) with
``gt_class_ids`` (N,), ``gt_bboxes`` (N, 4), ``gt_RTs`` (N, 4, 4) = [sR | t] (camera frame, OpenCV,
metres), ``gt_scales`` (N, 3) (model extents, NOCS units), ``gt_handle_visibility`` (N,),
``pred_class_ids`` (M,), ``pred_bboxes`` (M, 4), ``pred_scores`` (M,), ``pred_RTs`` (M, 4, 4),
``pred_scales`` (M, 3); optionally ``image_id`` and ``image_path``. Class ids 1..K follow
the category set (``datagen.categories``; the NOCS six by default). They load through ``common.safe_pickle``:
plain data only, a pickle that would run code is refused.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from common import safe_pickle
from common.errors import UserError
from common.fileio import atomic_pickle
from pipelines.data.size_prior import model_size
from pipelines.pose.umeyama_ransac import PoseEstimate

RESULT_KEYS: tuple[str, ...] = ("gt_class_ids", "gt_bboxes", "gt_RTs", "gt_scales", "gt_handle_visibility",
                                "pred_class_ids", "pred_bboxes", "pred_scores", "pred_RTs", "pred_scales")


def check_result(result: Mapping) -> dict[str, np.ndarray]:
    """Validates one image's results dict and returns its arrays (shapes below; empty arrays allowed).

    gt_class_ids (N,), gt_bboxes (N, 4), gt_RTs (N, 4, 4), gt_scales (N, 3), gt_handle_visibility
    (N,), pred_class_ids (M,), pred_bboxes (M, 4), pred_scores (M,), pred_RTs (M, 4, 4),
    pred_scales (M, 3). Raises ValueError ("missing key '...'" or "'...' has shape ...").
    """
    if not isinstance(result, Mapping):
        raise ValueError(f"a results entry must be a dict, got {type(result).__name__}")
    for key in RESULT_KEYS:
        if key not in result:
            raise ValueError(f"missing key '{key}'")
    out: dict[str, np.ndarray] = {}
    n = np.asarray(result["gt_class_ids"]).reshape(-1).shape[0] if np.ndim(result["gt_class_ids"]) <= 1 else -1
    m = np.asarray(result["pred_class_ids"]).reshape(-1).shape[0] if np.ndim(result["pred_class_ids"]) <= 1 else -1
    spec = {"gt_class_ids": ("N", ()), "gt_bboxes": ("N", (4,)), "gt_RTs": ("N", (4, 4)), "gt_scales": ("N", (3,)),
            "gt_handle_visibility": ("N", ()), "pred_class_ids": ("M", ()), "pred_bboxes": ("M", (4,)),
            "pred_scores": ("M", ()), "pred_RTs": ("M", (4, 4)), "pred_scales": ("M", (3,))}
    for key, (dim, tail) in spec.items():
        count = n if dim == "N" else m
        try:
            a = np.asarray(result[key])
        except (ValueError, TypeError):
            a = None
        expected = "(" + ", ".join([dim] + [str(t) for t in tail]) + ")"
        if a is None or count < 0 or a.dtype == object or not (np.issubdtype(a.dtype, np.number)
                                                               or a.dtype == bool):
            raise ValueError(f"'{key}' is not a numeric array of shape {expected}")
        if a.size == 0 and count == 0:
            a = a.reshape((0,) + tail)
        if a.shape != (count,) + tail:
            raise ValueError(f"'{key}' has shape {a.shape}, expected {expected} with {dim} = {count}")
        out[key] = a
    for key in ("gt_class_ids", "pred_class_ids", "gt_handle_visibility"):
        if not np.array_equal(out[key], np.round(out[key])):
            raise ValueError(f"'{key}' must hold integers")
        out[key] = out[key].astype(np.int64)
    for key in ("gt_RTs", "pred_RTs", "gt_scales", "pred_scales", "pred_scores"):
        out[key] = out[key].astype(np.float64)
    for key in ("gt_RTs", "pred_RTs"):
        if len(out[key]) and not (np.abs(out[key][:, 3] - [0.0, 0.0, 0.0, 1.0]) <= 1e-8).all():
            raise ValueError(f"'{key}' must have [0, 0, 0, 1] as last row")
    return out


def _load_one(path: Path) -> dict[str, Any]:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UserError(f"cannot read results file {path}: {e.strerror}") from None
    obj = safe_pickle.loads(data, f"results file {path}")  # plain data only: a file from others never runs code
    if not isinstance(obj, Mapping):
        raise UserError(f"results file {path} holds a {type(obj).__name__}, expected a dict")
    try:
        arrays = check_result(obj)
    except ValueError as e:
        raise UserError(f"results file {path}: {e}") from None
    out = dict(obj)
    out.update(arrays)
    return out


def load_results(results_dir: str | Path) -> list[dict[str, Any]]:
    """Every ``*.pkl`` in ``results_dir`` (sorted by name), validated; one dict per image.

    Raises UserError for a missing folder, a folder without pickles, an unreadable pickle, a
    missing key (naming the file and the key) or an array of the wrong shape.
    """
    d = Path(results_dir)
    if not d.exists():
        raise UserError(f"results folder does not exist: {d}")
    if not d.is_dir():
        raise UserError(f"results path is not a folder: {d}")
    files = sorted(p for p in d.glob("*.pkl") if p.is_file())
    if not files:
        raise UserError(f"no results pickles (*.pkl) in {d}")
    return [_load_one(p) for p in files]


def write_results(path: str | Path, result: Mapping[str, Any]) -> None:
    """Writes one image's results dict atomically as a protocol-2 pickle (the NOCS layout).

    ``result`` needs the keys listed in the module docstring (validated, ValueError otherwise);
    arrays are stored as numpy arrays; extra keys (``image_id``, ``image_path``, ...) are kept.
    """
    obj = dict(result)
    obj.update(check_result(result))
    atomic_pickle(path, obj)


def instance_ground_truth(label: Mapping[str, Any], i: int, models: Mapping[str, np.ndarray],
                          size_from_label: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Instance i's ground truth as the label stores it (datagen/labels.py; mugs in SPD's mug frame, the
    prior's): cam_T_obj (4, 4) = [s R | t] and size (3,) = 2 max |p| per axis of its model points in
    ``models`` (by model id); with ``size_from_label``, where its model is not there, the label's ``size``
    (else KeyError)."""
    sRT = np.eye(4)
    sRT[:3, :3] = float(np.asarray(label["scales"][i]).reshape(-1)[0]) * np.asarray(label["rotations"][i],
                                                                                   dtype=np.float64)
    sRT[:3, 3] = np.asarray(label["translations"][i], dtype=np.float64)
    name = str(label["model_list"][i])
    if name in models or not size_from_label:
        return sRT, model_size(np.asarray(models[name]))
    return sRT, np.asarray(label["size"][i], dtype=np.float64).reshape(3)


def label_ground_truth(label: Mapping[str, Any], models: Mapping[str, np.ndarray],
                       size_from_label: bool = False) -> dict[str, np.ndarray]:
    """The ``gt_*`` arrays of a frame's results dict from its label: each instance as ``instance_ground_truth``
    has it; handle_visibility 1 where the label has none."""
    n = len(label["instance_ids"])
    gts = [instance_ground_truth(label, i, models, size_from_label) for i in range(n)]
    return {"gt_class_ids": np.asarray(label["class_ids"], dtype=np.int64).reshape(-1),
            "gt_bboxes": np.asarray(label["bboxes"], dtype=np.int64).reshape(-1, 4),
            "gt_RTs": np.stack([g[0] for g in gts]) if gts else np.zeros((0, 4, 4)),
            "gt_scales": np.stack([g[1] for g in gts]) if gts else np.zeros((0, 3)),
            "gt_handle_visibility": np.asarray(label.get("handle_visibility", np.ones(n)),
                                               dtype=np.int64).reshape(-1)}


def no_ground_truth() -> dict[str, np.ndarray]:
    """The ``gt_*`` arrays of a frame without a label."""
    return {"gt_class_ids": np.zeros(0, np.int64), "gt_bboxes": np.zeros((0, 4), np.int64),
            "gt_RTs": np.zeros((0, 4, 4)), "gt_scales": np.zeros((0, 3)),
            "gt_handle_visibility": np.zeros(0, np.int64)}


def frame_result(image_path: str, ground_truth: Mapping[str, np.ndarray], class_ids: Sequence[int],
                 boxes: np.ndarray, scores: Sequence[float], estimates: Sequence[PoseEstimate]) -> dict[str, Any]:
    """One frame's results dict: its ground truth (``label_ground_truth``) and its M predictions, class ids (M,),
    boxes (M, 4) [y1, x1, y2, x2], scores (M,) and their poses."""
    return {"image_path": image_path, **ground_truth,
            "pred_class_ids": np.asarray(class_ids, dtype=np.int64).reshape(-1),
            "pred_bboxes": np.asarray(boxes, dtype=np.int64).reshape(-1, 4),
            "pred_scores": np.asarray(scores, dtype=np.float64).reshape(-1),
            "pred_RTs": np.stack([e.sRT for e in estimates]) if len(estimates) else np.zeros((0, 4, 4)),
            "pred_scales": np.stack([e.size for e in estimates]) if len(estimates) else np.zeros((0, 3))}
