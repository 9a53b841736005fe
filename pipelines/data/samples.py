"""NOCS-layout frames -> training and evaluation samples, built as SPD builds them (6D-ViT reuses it).

Sources. A ``FrameSource`` names where one split's frames, models and camera are. Three layouts:

- ``synthetic``: a dataset rendered by ``datagen render``: ``<root>/<split>_list.txt``,
  ``<root>/obj_models/<split>.pkl``, ``<root>/obj_models/mug_meta.pkl``, ``<root>/intrinsics.json``.
- ``camera``: CAMERA25 as SPD's preprocessing lays it out: ``<root>/CAMERA/<split>_list.txt``,
  ``<root>/obj_models/camera_<split>.pkl``, ``<root>/obj_models/mug_meta.pkl``, CAMERA intrinsics,
  3-channel composed depth (the reader decodes both depth encodings).
- ``real``: REAL275 likewise: ``<root>/Real/<split>_list.txt``, ``<root>/obj_models/real_<split>.pkl``.

Sample recipe (shared/spec/data.md). One instance per image (random in training), a square crop
of side (max(h, w) // 40 + 1) * 40 (at most 440) centred on its box and shifted inside the image;
``choose`` = crop pixels with mask == id and depth > 0, a random subset of n_pts or wrap-padded;
points back-projected there (OpenCV camera frame, metres); nocs = decoded coord there; the crop is
resized to img_size and ``choose`` remapped; ImageNet normalisation. Training adds colour jitter
(of the resized crop, as SPD's loader does), one global shift U(-0.01, 0.01)^3 m to the points and
the translation, and per-point jitter. ``crop_instance`` decodes an instance once and
``crop_sample`` / ``instance_sample`` draw samples from it (what the instance cache reuses).
Labels are read as stored: cam_T_obj = [sR | t], p_cam = s R p + t, where for mugs p and the
label are in SPD's mug frame (SPD's preprocessing writes mug labels that way, and so does datagen:
datagen/labels.py). Only the mugs' NOCS coordinates move, nocs <- s0 (nocs + T0) with the model's
(T0, s0) of mug_meta.pkl. Symmetric classes (bottle, bowl, can) get the canonical rotation about y; with
``hidden_mugs_symmetric`` so does a mug whose label says its handle is hidden (handle_visibility 0), as
the NOCS protocol scores it (not in SPD: SPD's training labels have no handle visibility).
A rendered dataset of an older format (mug labels in the plain frame) is refused with a line that
says to re-render it.

Randomness: each sample draws from ``np.random.default_rng((seed, epoch, index))``, so a sample is
the same whatever the number of DataLoader workers and whichever worker builds it.
A frame that fails to load yields ``None``; ``collate`` drops those and counts them.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from common.errors import UserError
from datagen.categories import CATEGORIES
from datagen.labels import to_mug_frame
from datagen.nocs_io import FORMAT, decode_coord, read_color, read_coord_bgr, read_depth, read_label, read_mask
from pipelines.data.instance_choice import instance_order, weights_or_none

CAMERA_K = (577.5, 577.5, 319.5, 239.5)
REAL_K = (591.0125, 590.16775, 322.525, 244.11084)
SYMMETRIC_IDS = tuple(CATEGORIES.index(c) for c in ("bottle", "bowl", "can"))  # 0-indexed
MUG_ID = CATEGORIES.index("mug")
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
MIN_PIXELS = 64  # SPD drops instances with fewer valid-depth pixels


@dataclass(frozen=True)
class FrameSource:
    """One split of one dataset: frame prefixes, object models, mug meta and intrinsics."""

    name: str
    root: Path  # list entries are relative to this
    prefixes: tuple[str, ...]
    models: dict  # model_id -> (1024, 3) float32 (mugs in the mug frame)
    mug_meta: dict  # model_id -> [T0 (3,), s0]
    K: tuple[float, float, float, float]  # fx, fy, cx, cy


def _read_pickle(path: Path, what: str) -> Any:
    if not path.is_file():
        raise UserError(f"{what} not found: {path}")
    with path.open("rb") as fh:
        try:
            return pickle.load(fh)
        except UnicodeDecodeError:  # Python 2 pickles of the original NOCS tools
            fh.seek(0)
            return pickle.load(fh, encoding="latin1")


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
                           (intr["fx"], intr["fy"], intr["cx"], intr["cy"]))
    if kind in ("camera", "real"):
        sub = "CAMERA" if kind == "camera" else "Real"
        return FrameSource(f"{kind}:{split}", root / sub, _read_list(root / sub / f"{split}_list.txt"),
                           _read_pickle(root / "obj_models" / f"{kind}_{split}.pkl", "object models"),
                           _read_pickle(root / "obj_models" / "mug_meta.pkl", "mug meta"),
                           CAMERA_K if kind == "camera" else REAL_K)
    raise UserError(f"unknown dataset kind '{kind}' (expected synthetic, camera or real)")


# ---------------------------------------------------------------------------------------------
# The recipe, as small pure functions


def square_crop(bbox: np.ndarray, height: int, width: int, max_side: int = 440) -> tuple[int, int, int, int]:
    """SPD's crop window (rmin, rmax, cmin, cmax) for a box [y1, x1, y2, x2] (y2, x2 exclusive)."""
    y1, x1, y2, x2 = (int(v) for v in bbox)
    side = min((max(y2 - y1, x2 - x1) // 40 + 1) * 40, max_side, height, width)
    cy, cx = (y1 + y2) // 2, (x1 + x2) // 2
    rmin, cmin = cy - side // 2, cx - side // 2
    rmin = int(np.clip(rmin, 0, height - side))
    cmin = int(np.clip(cmin, 0, width - side))
    return rmin, rmin + side, cmin, cmin + side


def _subset(n_valid: int, n_pts: int, rng: np.random.Generator | None) -> np.ndarray:
    """Positions into a list of n_valid pixels: a sorted random subset of n_pts, or all wrap-padded."""
    if n_valid == 0:
        raise ValueError("no valid pixel to choose from")
    if n_valid > n_pts:
        sel = rng.choice(n_valid, n_pts, replace=False) if rng is not None else \
            np.linspace(0, n_valid - 1, n_pts).round().astype(np.int64)
        return np.sort(sel)
    return np.pad(np.arange(n_valid), (0, n_pts - n_valid), mode="wrap")


def sample_choose(valid: np.ndarray, n_pts: int, rng: np.random.Generator | None) -> np.ndarray:
    """Flat crop indices of ``valid`` pixels: a random subset of n_pts, or wrap-padded if fewer.

    With rng None (deterministic evaluation) the subset is evenly strided over the valid pixels in
    raster order, so that it covers the whole instance as SPD's random test-time subset does; the
    first n_pts pixels would be a strip along the top of a large object.
    """
    choose = np.flatnonzero(valid)
    return choose[_subset(len(choose), n_pts, rng)]


def remap_choose(choose: np.ndarray, crop_side: int, img_size: int) -> np.ndarray:
    """Crop pixel indices -> indices into the resized (img_size x img_size) crop."""
    ratio = img_size / crop_side
    rows, cols = choose // crop_side, choose % crop_side
    return (np.floor(rows * ratio) * img_size + np.floor(cols * ratio)).astype(np.int64)


def symmetric_canonical(R: np.ndarray) -> np.ndarray:
    """The rotation S about y with R S canonical for a y-symmetric object (SPD's map)."""
    a, b = R[0, 0] + R[2, 2], R[0, 2] - R[2, 0]
    n = np.hypot(a, b)
    c, s = (1.0, 0.0) if n < 1e-12 else (a / n, b / n)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, brightness=0.2, contrast=0.2, saturation=0.2,
                 hue=0.05) -> np.ndarray:
    """torchvision-style ColorJitter(0.2, 0.2, 0.2, 0.05) on a uint8 RGB image, in random order."""
    img = rgb.astype(np.float32) / 255.0
    for op in rng.permutation(4):
        if op == 0:
            img = img * rng.uniform(1 - brightness, 1 + brightness)
        elif op == 1:
            gray = (img @ np.array([0.299, 0.587, 0.114], np.float32)).mean()
            img = (img - gray) * rng.uniform(1 - contrast, 1 + contrast) + gray
        elif op == 2:
            gray = (img @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
            img = (img - gray) * rng.uniform(1 - saturation, 1 + saturation) + gray
        else:
            hsv = cv2.cvtColor(np.clip(img, 0, 1), cv2.COLOR_RGB2HSV)  # float: H in [0, 360)
            hsv[..., 0] = (hsv[..., 0] + 360.0 * rng.uniform(-hue, hue)) % 360.0
            img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        img = np.clip(img, 0.0, 1.0)
    return (img * 255.0 + 0.5).astype(np.uint8)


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


def check_label(label: dict, where: str) -> None:
    """A frame's label has the recipe's keys, one class id in 1..6 per instance and, if it has handle_visibility,
    one of those per instance; or UserError naming ``where``."""
    for key in LABEL_KEYS:
        if key not in label:
            raise UserError(f"{where} has no key '{key}'")
    ids = np.asarray(label["class_ids"]).reshape(-1)
    if len(ids) != len(label["instance_ids"]) or not np.all((ids >= 1) & (ids <= len(CATEGORIES))):
        raise UserError(f"{where}: expected one class id in 1..{len(CATEGORIES)} per instance, got "
                        f"{ids.tolist()} for {len(label['instance_ids'])} instances")
    vis = label.get("handle_visibility")  # optional (SPD's CAMERA labels have none), one per instance if there
    if vis is not None and np.asarray(vis).reshape(-1).shape != (len(label["instance_ids"]),):
        raise UserError(f"{where}: expected one handle_visibility per instance ({len(label['instance_ids'])}), "
                        f"got {np.asarray(vis).reshape(-1).tolist()}")


def read_frame(prefix: str) -> Frame:
    label = read_label(prefix + "_label.pkl")
    check_label(label, prefix + "_label.pkl")
    coord_bgr = read_coord_bgr(prefix + "_coord.png")
    return Frame(read_color(prefix + "_color.png"), read_depth(prefix + "_depth.png"),
                 read_mask(prefix + "_mask.png"), decode_coord(coord_bgr), label, coord_bgr)


@dataclass
class Crop:
    """One instance's crop, decoded once: what every sample of it is drawn from."""

    window: np.ndarray  # (4,) int64 rmin, rmax, cmin, cmax (a square of side rmax - rmin)
    rgb: np.ndarray  # (S, S, 3) uint8, the window resized to img_size (colour jitter comes after)
    pixels: np.ndarray  # (P,) int64 crop indices (row-major in the window) of mask & depth > 0, ascending
    depth: np.ndarray  # (P,) uint16 mm at those pixels


def crop_instance(rgb: np.ndarray, depth: np.ndarray, inst_mask: np.ndarray, bbox: np.ndarray,
                  img_size: int) -> Crop | None:
    """SPD's crop of an instance given its mask (H, W) bool and box; None below 64 valid pixels."""
    H, W = depth.shape
    if inst_mask.shape != (H, W):
        raise ValueError(f"mask must be {(H, W)}, got {inst_mask.shape}")
    rmin, rmax, cmin, cmax = square_crop(np.asarray(bbox), H, W)
    crop_depth = depth[rmin:rmax, cmin:cmax]
    valid = inst_mask[rmin:rmax, cmin:cmax] & (crop_depth > 0)
    pixels = np.flatnonzero(valid)
    if len(pixels) < MIN_PIXELS:
        return None
    crop = cv2.resize(rgb[rmin:rmax, cmin:cmax], (img_size, img_size), interpolation=cv2.INTER_LINEAR)
    return Crop(np.array([rmin, rmax, cmin, cmax], dtype=np.int64), crop, pixels.astype(np.int64),
                crop_depth.ravel()[pixels])


def crop_sample(crop: Crop, K: tuple[float, float, float, float], n_pts: int, rng: np.random.Generator | None,
                augment: bool) -> dict[str, np.ndarray]:
    """The network inputs drawn from a crop: rgb (3, S, S) normalised, points (N, 3) metres, choose (N,)
    into the resized crop, raw_choose (N,) into the window, sel (N,) positions into ``crop.pixels``, window.

    As SPD: a random subset of n_pts valid pixels (wrap-padded if fewer), then colour jitter of the
    resized crop (training).
    """
    sel = _subset(len(crop.pixels), n_pts, rng)
    choose = crop.pixels[sel]
    rmin, rmax, cmin, _ = (int(v) for v in crop.window)
    side = rmax - rmin
    img_size = crop.rgb.shape[0]
    fx, fy, cx, cy = K
    rows, cols = choose // side + rmin, choose % side + cmin
    z = crop.depth[sel].astype(np.float32) / 1000.0
    points = np.stack([(cols - cx) * z / fx, (rows - cy) * z / fy, z], axis=1).astype(np.float32)  # (N, 3)
    img = color_jitter(crop.rgb, rng) if augment else crop.rgb
    img = ((img.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)  # (3, S, S)
    return {"rgb": np.ascontiguousarray(img, dtype=np.float32), "points": points,
            "choose": remap_choose(choose, side, img_size), "raw_choose": choose.astype(np.int64),
            "sel": sel, "window": crop.window.copy()}


def crop_inputs(rgb: np.ndarray, depth: np.ndarray, inst_mask: np.ndarray, bbox: np.ndarray,
                K: tuple[float, float, float, float], img_size: int, n_pts: int, rng: np.random.Generator | None,
                augment: bool) -> dict[str, np.ndarray] | None:
    """The network inputs of one instance given its mask (H, W) bool and box; None below 64 pixels.

    Returns rgb (3, S, S) normalised, points (N, 3) metres, choose (N,) into the resized crop,
    raw_choose (N,) into the crop, and the crop window (``crop_instance`` then ``crop_sample``).
    """
    crop = crop_instance(rgb, depth, inst_mask, bbox, img_size)
    if crop is None:
        return None
    smp = crop_sample(crop, K, n_pts, rng, augment)
    smp.pop("sel")
    return smp


@dataclass
class Instance:
    """A labelled instance of a frame, decoded once (the instance cache stores these)."""

    crop: Crop
    coord: np.ndarray  # (P, 3) at crop.pixels: uint8 BGR as the coord PNG holds it (decoded per sample), or
    # float32 NOCS for a frame that was not read from a PNG
    cat: int  # 0-indexed category
    model: str  # model id in the source's object models
    scale: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    handle_visible: bool = True  # the label's handle_visibility (mugs; True where the label has none)


def handle_visible(label: dict, idx: int) -> bool:
    """The label's handle_visibility of instance ``idx``; True where the label has none (SPD's CAMERA labels)."""
    vis = label.get("handle_visibility")
    return True if vis is None else bool(np.asarray(vis).reshape(-1)[idx])


def decode_instance(frame: Frame, idx: int, img_size: int, coord_bgr: np.ndarray | None = None) -> Instance | None:
    """Instance ``idx`` of ``frame`` (label order), or None when it has fewer than 64 valid pixels.

    coord_bgr: the raw coord image (H, W, 3) uint8 BGR when the caller has it; else frame.coord is kept.
    """
    lab = frame.label
    inst_id = int(lab["instance_ids"][idx])
    crop = crop_instance(frame.rgb, frame.depth, frame.mask == inst_id, lab["bboxes"][idx], img_size)
    if crop is None:
        return None
    rmin, rmax, cmin, cmax = (int(v) for v in crop.window)
    coord = (frame.coord if coord_bgr is None else coord_bgr)[rmin:rmax, cmin:cmax]
    return Instance(crop, coord.reshape(-1, 3)[crop.pixels], int(lab["class_ids"][idx]) - 1,
                    str(lab["model_list"][idx]), float(np.asarray(lab["scales"][idx]).reshape(-1)[0]),
                    np.asarray(lab["rotations"][idx], dtype=np.float64),
                    np.asarray(lab["translations"][idx], dtype=np.float64), handle_visible(lab, idx))


def instance_sample(inst: Instance, source: FrameSource, priors: np.ndarray, n_pts: int,
                    rng: np.random.Generator | None, augment: bool,
                    hidden_mugs_symmetric: bool = False) -> dict[str, np.ndarray]:
    """SPD's training / evaluation sample drawn from a decoded instance (see the module docstring)."""
    smp = crop_sample(inst.crop, source.K, n_pts, rng, augment)
    smp.pop("window")
    sel = smp.pop("sel")
    coord = inst.coord[sel]
    nocs = (decode_coord(coord[:, None, :])[:, 0, :] if coord.dtype == np.uint8 else coord).astype(np.float32)
    points = smp["points"]
    cat, s, R, t = inst.cat, inst.scale, inst.rotation, inst.translation
    if inst.model not in source.models:
        raise UserError(f"model '{inst.model}' of a label is not in the object models of {source.name}")
    model = np.asarray(source.models[inst.model], dtype=np.float32)
    if cat == MUG_ID:  # the label is in the mug frame already; the coord map is not
        if inst.model not in source.mug_meta:
            raise UserError(f"mug model '{inst.model}' is not in the mug meta of {source.name}")
        T0, s0 = source.mug_meta[inst.model]
        nocs = to_mug_frame(nocs, T0, s0)
    if augment:
        shift = rng.uniform(-0.01, 0.01, 3)
        points = points + shift.astype(np.float32)
        t = t + shift
        points = points + np.clip(0.001 * rng.standard_normal(points.shape), -0.005, 0.005).astype(np.float32)
    if cat in SYMMETRIC_IDS or (hidden_mugs_symmetric and cat == MUG_ID and not inst.handle_visible):
        S = symmetric_canonical(R)
        R = R @ S
        nocs = (nocs @ S).astype(np.float32)
    sRT = np.eye(4)
    sRT[:3, :3] = s * R
    sRT[:3, 3] = t
    smp.update({
        "points": points.astype(np.float32), "cat_id": np.int64(cat), "prior": priors[cat].astype(np.float32),
        "model": model, "nocs": nocs, "scale": np.float32(s), "rotation": R.astype(np.float32),
        "translation": t.astype(np.float32), "sRT": sRT.astype(np.float32),
    })
    return smp


def build_sample(frame: Frame, idx: int, source: FrameSource, priors: np.ndarray, img_size: int, n_pts: int,
                 rng: np.random.Generator | None, augment: bool,
                 hidden_mugs_symmetric: bool = False) -> dict[str, np.ndarray] | None:
    """The SPD sample of instance ``idx`` of ``frame``; None when it has < 64 valid pixels.

    With ``augment`` False and ``rng`` None the sample is deterministic (evaluation).
    """
    inst = decode_instance(frame, idx, img_size, frame.coord_bgr)
    return None if inst is None else instance_sample(inst, source, priors, n_pts, rng, augment, hidden_mugs_symmetric)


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


# ---------------------------------------------------------------------------------------------
# torch datasets


class TrainDataset(torch.utils.data.Dataset):
    """Training samples from one or more sources: one random instance of each listed frame.

    category_weights: one positive weight per category for the choice of the instance within a frame
    (``instance_choice.instance_order``); None or equal weights: uniform, SPD's.

    cache: an ``instance_cache.InstanceCache`` of the same sources and img_size; samples are then
    drawn from it instead of the files, and are the same samples.

    hidden_mugs_symmetric: a mug whose handle is hidden gets the canonical rotation about y, as the
    symmetric classes do (its NOCS target is otherwise ambiguous up to that rotation).
    """

    def __init__(self, sources: list[FrameSource], priors: np.ndarray, img_size: int = 256, n_pts: int = 1024,
                 augment: bool = True, seed: int = 0, length: int | None = None, cache=None,
                 category_weights: tuple[float, ...] | None = None, hidden_mugs_symmetric: bool = False):
        if priors.shape[0] != len(CATEGORIES) or priors.ndim != 3 or priors.shape[2] != 3:
            raise ValueError(f"priors must be (6, Nc, 3), got {priors.shape}")
        self.category_weights = weights_or_none(category_weights, len(CATEGORIES))  # None: uniform
        if img_size % 32:
            raise ValueError(f"img_size must be a multiple of 32, got {img_size}")
        self.items = [(s, p) for s in sources for p in s.prefixes]
        if not self.items:
            raise UserError("no training frames")
        self.priors, self.img_size, self.n_pts, self.augment = priors, img_size, n_pts, augment
        self.seed, self.epoch = seed, 0
        self.hidden_mugs_symmetric = hidden_mugs_symmetric
        self.length = length or len(self.items)
        self.cache = cache
        if cache is not None:
            if cache.info["img_size"] != img_size:
                raise ValueError(f"the instance cache holds {cache.info['img_size']} px crops, not {img_size}")
            # item -> the cache's frame row (a weighted source's copies share their rows)
            from pipelines.data.instance_cache import frames_of

            row = {(s.name, str(s.root), p): k for k, (s, p) in enumerate(frames_of(sources))}
            if len(cache.frames) != len(row):
                raise ValueError(f"the instance cache has {len(cache.frames)} frames, the sources {len(row)}")
            self.rows = [row[(s.name, str(s.root), p)] for s, p in self.items]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict | None:
        rng = np.random.default_rng((self.seed, self.epoch, index))
        item = index % len(self.items) if self.length == len(self.items) else int(rng.integers(len(self.items)))
        source, prefix = self.items[item]
        try:
            if self.cache is not None:
                got = self.cache.frame(self.rows[item])
                if got is None:
                    return None
                stored, n = got
                cats = {} if self.category_weights is None else \
                    {i: int(self.cache.arrays["category"][r]) for i, r in stored.items()}
                for idx in instance_order(rng, cats, n, self.category_weights):  # the first valid one, as below
                    if int(idx) in stored:
                        inst = self.cache.instance(stored[int(idx)])
                        return instance_sample(inst, source, self.priors, self.n_pts, rng, self.augment,
                                               self.hidden_mugs_symmetric)
                return None
            frame = read_frame(str(source.root / prefix))
            cats = {} if self.category_weights is None else \
                {i: int(c) - 1 for i, c in enumerate(np.asarray(frame.label["class_ids"]).reshape(-1))}
            for idx in instance_order(rng, cats, len(frame.label["instance_ids"]), self.category_weights):
                # the first instance with enough valid pixels
                sample = build_sample(frame, int(idx), source, self.priors, self.img_size, self.n_pts, rng,
                                      self.augment, self.hidden_mugs_symmetric)
                if sample is not None:
                    return sample
        except (UserError, OSError, ValueError, KeyError, pickle.UnpicklingError, EOFError):
            return None
        return None


def spread_subset(n: int, max_frames: int | None) -> np.ndarray:
    """Indices of at most ``max_frames`` of ``n`` frames (all for 0 / None), spread evenly over the split
    so that a subset spans many scene layouts."""
    return np.arange(n) if not max_frames or max_frames >= n else \
        np.unique(np.linspace(0, n - 1, max_frames).round().astype(int))


@dataclass(frozen=True)
class EvalItem:
    frame: int  # index into the source's prefixes
    instance: int  # index into the frame's label


class EvalDataset(torch.utils.data.Dataset):
    """Deterministic samples of every ground-truth instance of every frame (ground-truth masks).

    With ``gt_samples`` False only the decoded frame and its label are returned (detection input).
    """

    def __init__(self, source: FrameSource, priors: np.ndarray, img_size: int = 256, n_pts: int = 1024,
                 max_frames: int | None = None, gt_samples: bool = True):
        self.source, self.priors, self.img_size, self.n_pts = source, priors, img_size, n_pts
        self.gt_samples = gt_samples
        self.frames = spread_subset(len(source.prefixes), max_frames)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, k: int) -> dict | None:
        """All samples of the k-th selected frame plus the frame's ground truth for the results file."""
        f = int(self.frames[k])
        prefix = str(self.source.root / self.source.prefixes[f])
        try:
            frame = read_frame(prefix)
        except (UserError, OSError, ValueError, pickle.UnpicklingError, EOFError):
            return None
        lab = frame.label
        samples, kept = [], []
        for i in range(len(lab["instance_ids"]) if self.gt_samples else 0):
            smp = build_sample(frame, i, self.source, self.priors, self.img_size, self.n_pts, None, False)
            if smp is not None:
                samples.append(smp)
                kept.append(i)
        return {"frame": f, "prefix": prefix, "data": frame, "label": lab, "kept": kept, "samples": samples}


def collate(batch: list[dict | None]) -> dict[str, Any]:
    """Stacks samples into tensors, dropping the None of frames that failed; counts them."""
    good = [b for b in batch if b is not None]
    out: dict[str, Any] = {"n_skipped": len(batch) - len(good)}
    if good:
        for key in good[0]:
            out[key] = torch.from_numpy(np.stack([b[key] for b in good]))
    return out


def worker_init(worker_id: int) -> None:
    """Keeps each DataLoader worker single-threaded (samples carry their own seeds)."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
