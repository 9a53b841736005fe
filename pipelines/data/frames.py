"""NOCS-layout frames: where a split's frames are (sources), one frame's files decoded, detections files.

Sources. A ``FrameSource`` names where one split's frames, models and camera are. Three layouts:

- ``synthetic``: a dataset rendered by ``datagen render``: ``<root>/<split>_list.txt``,
  ``<root>/obj_models/<split>.pkl``, ``<root>/obj_models/mug_meta.pkl``, ``<root>/intrinsics.json``.
- ``camera``: CAMERA25 as SPD's preprocessing lays it out: ``<root>/CAMERA/<split>_list.txt``,
  ``<root>/obj_models/camera_<split>.pkl``, ``<root>/obj_models/mug_meta.pkl``, CAMERA intrinsics,
  3-channel composed depth (the reader decodes both depth encodings).
- ``real``: REAL275 likewise: ``<root>/Real/<split>_list.txt``, ``<root>/obj_models/real_<split>.pkl``.

A rendered dataset of an older format (mug labels in the plain frame) is refused with a line that
says to re-render it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common import safe_pickle
from common.errors import UserError
from datagen.categories import NOCS, CategorySet
from datagen.nocs_io import FORMAT, decode_coord, read_color, read_coord_bgr, read_depth, read_label, read_mask

CAMERA_K = (577.5, 577.5, 319.5, 239.5)
REAL_K = (591.0125, 590.16775, 322.525, 244.11084)


@dataclass(frozen=True)
class FrameSource:
    """One split of one dataset: frame prefixes, object models, mug meta and intrinsics."""

    name: str
    root: Path  # list entries are relative to this
    prefixes: tuple[str, ...]
    models: dict  # model_id -> (1024, 3) float32 (mugs in the mug frame)
    mug_meta: dict  # model_id -> [T0 (3,), s0]
    K: tuple[float, float, float, float]  # fx, fy, cx, cy
    categories: CategorySet = NOCS  # class id k + 1 is categories.names[k] (a dataset's categories.json)


def _read_pickle(path: Path, what: str) -> Any:
    if not path.is_file():
        raise UserError(f"{what} not found: {path}")
    return safe_pickle.load(path)  # plain data only: a file from others never runs code


def _read_list(path: Path) -> tuple[str, ...]:
    if not path.is_file():
        raise UserError(f"frame list not found: {path}")
    lines = tuple(ln.strip() for ln in path.read_text().splitlines() if ln.strip())
    if not lines:
        raise UserError(f"frame list is empty: {path}")
    return lines


def _check_format(root: Path) -> None:
    """A rendered dataset must be of this version's format (the mug-label convention changed in 2)."""
    path = root / "dataset.json"
    try:
        fmt = json.loads(path.read_text()).get("format") if path.is_file() else None
    except ValueError:
        fmt = None
    if fmt != FORMAT:
        raise UserError(f"{root} was rendered in format {fmt or 'unknown (no dataset.json)'}, this version reads "
                        f"{FORMAT} (mug labels in SPD's mug frame): re-render it with datagen render into a new "
                        f"folder")


def open_source(root: str | Path, split: str, kind: str = "synthetic") -> FrameSource:
    """Opens one split of a dataset laid out as ``kind`` (synthetic, camera or real)."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"data folder not found: {root}")
    if kind == "synthetic":
        intr_path = root / "intrinsics.json"
        if not intr_path.is_file():
            raise UserError(f"not a rendered dataset (no intrinsics.json): {root}")
        _check_format(root)
        intr = json.loads(intr_path.read_text())
        return FrameSource(f"synthetic:{split}", root, _read_list(root / f"{split}_list.txt"),
                           _read_pickle(root / "obj_models" / f"{split}.pkl", "object models"),
                           _read_pickle(root / "obj_models" / "mug_meta.pkl", "mug meta"),
                           (intr["fx"], intr["fy"], intr["cx"], intr["cy"]), dataset_categories(root))
    if kind in ("camera", "real"):
        sub = "CAMERA" if kind == "camera" else "Real"
        return FrameSource(f"{kind}:{split}", root / sub, _read_list(root / sub / f"{split}_list.txt"),
                           _read_pickle(root / "obj_models" / f"{kind}_{split}.pkl", "object models"),
                           _read_pickle(root / "obj_models" / "mug_meta.pkl", "mug meta"),
                           CAMERA_K if kind == "camera" else REAL_K)
    raise UserError(f"unknown dataset kind '{kind}' (expected synthetic, camera or real)")


def dataset_categories(root: Path) -> CategorySet:
    """The category set a rendered dataset was rendered with: its categories.json, or the NOCS six without one."""
    path = Path(root) / "categories.json"
    if not path.is_file():
        return NOCS
    try:
        desc = json.loads(path.read_text())
    except ValueError as e:
        raise UserError(f"{path} does not parse ({e})") from None
    return CategorySet.from_description(desc, str(path))


def frames_of(sources: list[FrameSource]) -> list[tuple[FrameSource, str]]:
    """The distinct (source, prefix) pairs of the training sources (a weighted source is listed several times)."""
    seen, out = set(), []
    for s in sources:
        if s.name + str(s.root) in seen:
            continue
        seen.add(s.name + str(s.root))
        out += [(s, p) for p in s.prefixes]
    return out


@dataclass
class Frame:
    """The decoded files of one frame (what the recipe needs)."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) uint16 mm
    mask: np.ndarray  # (H, W) uint8
    coord: np.ndarray  # (H, W, 3) float32 NOCS in [-0.5, 0.5]
    label: dict
    coord_bgr: np.ndarray | None = None  # (H, W, 3) uint8 as read (what the instance cache stores)


LABEL_KEYS = ("instance_ids", "class_ids", "bboxes", "scales", "rotations", "translations", "model_list")


def check_label(label: dict, where: str, n_classes: int = len(NOCS)) -> None:
    """A frame's label has the recipe's keys, one class id in 1..n_classes per instance and, if it has
    handle_visibility, one of those per instance; or UserError naming ``where``."""
    for key in LABEL_KEYS:
        if key not in label:
            raise UserError(f"{where} has no key '{key}'")
    ids = np.asarray(label["class_ids"]).reshape(-1)
    if len(ids) != len(label["instance_ids"]) or not np.all((ids >= 1) & (ids <= n_classes)):
        raise UserError(f"{where}: expected one class id in 1..{n_classes} per instance, got "
                        f"{ids.tolist()} for {len(label['instance_ids'])} instances")
    vis = label.get("handle_visibility")  # optional (SPD's CAMERA labels have none), one per instance if there
    if vis is not None and np.asarray(vis).reshape(-1).shape != (len(label["instance_ids"]),):
        raise UserError(f"{where}: expected one handle_visibility per instance ({len(label['instance_ids'])}), "
                        f"got {np.asarray(vis).reshape(-1).tolist()}")


def read_frame(prefix: str, n_classes: int = len(NOCS)) -> Frame:
    label = read_label(prefix + "_label.pkl")
    check_label(label, prefix + "_label.pkl", n_classes)
    coord_bgr = read_coord_bgr(prefix + "_coord.png")
    return Frame(read_color(prefix + "_color.png"), read_depth(prefix + "_depth.png"),
                 read_mask(prefix + "_mask.png"), decode_coord(coord_bgr), label, coord_bgr)


def read_detections(path: str | Path) -> dict[str, np.ndarray]:
    """A Mask R-CNN results pickle of the NOCS / SPD layout: class_ids, rois, scores, masks (H, W, K)."""
    det = _read_pickle(Path(path), "detections file")
    for key in ("class_ids", "rois", "scores", "masks"):
        if key not in det:
            raise UserError(f"detections file {path} has no key '{key}'")
    return det


def detections_path(folder: str | Path, prefix: str) -> Path:
    """SPD's name of the detections of a frame: results_<split>_<scene>_<frame>.pkl (the last three parts of
    its prefix; a prefix of fewer parts, as a user's own frames may have, joins the ones it has)."""
    parts = prefix.strip("/").split("/")
    return Path(folder) / f"results_{'_'.join(parts[-3:])}.pkl"


def spread_subset(n: int, max_frames: int | None) -> np.ndarray:
    """Indices of at most ``max_frames`` of ``n`` frames (all for 0 / None), spread evenly over the split
    so that a subset spans many scene layouts."""
    return np.arange(n) if not max_frames or max_frames >= n else \
        np.unique(np.linspace(0, n - 1, max_frames).round().astype(int))
