"""SPD's sample recipe: an instance of a decoded frame -> the network's inputs and targets (6D-ViT reuses it).

Sample recipe (docs/format.md, "Training samples"). One instance per image (random in training), a square crop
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
(T0, s0) of mug_meta.pkl. Symmetric classes (the source's category set says which: bottle, bowl, can
of the NOCS six) get the canonical rotation about y; with ``hidden_mugs_symmetric`` so does a mug whose
label says its handle is hidden (handle_visibility 0), as the NOCS protocol scores it (not in SPD:
SPD's training labels have no handle visibility). An N-fold symmetric category gets the nearest of its
N equal poses to that canonical one (``nfold_canonical``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from common.errors import UserError
from datagen.labels import to_mug_frame
from datagen.nocs_io import decode_coord
from pipelines.data.backdrop import object_mask, swap_backdrop
from pipelines.data.frames import Frame, FrameSource
from pipelines.data.frayed import frayed_edge
from pipelines.data.sensor import camera_colour

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
MIN_PIXELS = 64  # SPD drops instances with fewer valid-depth pixels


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


def nfold_canonical(R: np.ndarray, folds: int) -> np.ndarray:
    """The rotation S about y by a multiple of 2 pi / folds with R S nearest to the continuous canonical pose
    (``symmetric_canonical``): the one representative of an N-fold symmetric object's N equal poses."""
    target = symmetric_canonical(R)
    best, best_tr = np.eye(3), -np.inf
    for k in range(folds):
        a = 2 * np.pi * k / folds
        c, s = np.cos(a), np.sin(a)
        Sk = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
        tr = float(np.trace(target.T @ Sk))
        if tr > best_tr + 1e-12:
            best, best_tr = Sk, tr
    return best


def target_symmetry(R: np.ndarray, folds: int) -> np.ndarray:
    """The rotation S about y that makes a training target unique: SPD's map (folds 0, continuous), the nearest
    of the N equal poses (N-fold), the identity (folds 1, none)."""
    if folds == 0:
        return symmetric_canonical(R)
    if folds >= 2:
        return nfold_canonical(R, folds)
    return np.eye(3)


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
class Crop:
    """One instance's crop, decoded once: what every sample of it is drawn from."""

    window: np.ndarray  # (4,) int64 rmin, rmax, cmin, cmax (a square of side rmax - rmin)
    rgb: np.ndarray  # (S, S, 3) uint8, the window resized to img_size (colour jitter comes after)
    pixels: np.ndarray  # (P,) int64 crop indices (row-major in the window) of mask & depth > 0, ascending
    depth: np.ndarray  # (P,) uint16 mm at those pixels


def crop_instance(rgb: np.ndarray, depth: np.ndarray, inst_mask: np.ndarray, bbox: np.ndarray,
                  img_size: int, reject_frayed: bool = False) -> Crop | None:
    """SPD's crop of an instance given its mask (H, W) bool and box; None below 64 valid pixels. With
    ``reject_frayed`` the mask's frayed edge (``frayed.frayed_edge``) is not among its valid pixels."""
    H, W = depth.shape
    if inst_mask.shape != (H, W):
        raise ValueError(f"mask must be {(H, W)}, got {inst_mask.shape}")
    rmin, rmax, cmin, cmax = square_crop(np.asarray(bbox), H, W)
    crop_depth = depth[rmin:rmax, cmin:cmax]
    valid = inst_mask[rmin:rmax, cmin:cmax] & (crop_depth > 0)
    if reject_frayed:
        valid &= ~frayed_edge(crop_depth, valid)
    pixels = np.flatnonzero(valid)
    if len(pixels) < MIN_PIXELS:
        return None
    crop = cv2.resize(rgb[rmin:rmax, cmin:cmax], (img_size, img_size), interpolation=cv2.INTER_LINEAR)
    return Crop(np.array([rmin, rmax, cmin, cmax], dtype=np.int64), crop, pixels.astype(np.int64),
                crop_depth.ravel()[pixels])


def crop_sample(crop: Crop, K: tuple[float, float, float, float], n_pts: int, rng: np.random.Generator | None,
                augment: bool, colour: float = 0.0, backdrop: float = 0.0) -> dict[str, np.ndarray]:
    """The network inputs drawn from a crop: rgb (3, S, S) normalised, points (N, 3) metres, choose (N,)
    into the resized crop, raw_choose (N,) into the window, sel (N,) positions into ``crop.pixels``, window.

    As SPD: a random subset of n_pts valid pixels (wrap-padded if fewer), then colour jitter of the
    resized crop (training); with probability ``backdrop`` (training) a dead-leaves image around the object
    (``backdrop.swap_backdrop``), then with probability ``colour`` a real camera's colour effects
    (``sensor.camera_colour``).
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
    if augment and backdrop > 0 and rng.random() < backdrop:
        img = swap_backdrop(img, object_mask(crop.pixels, side, img_size), rng)
    if augment and colour > 0 and rng.random() < colour:
        img = camera_colour(img, rng)
    img = ((img.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)  # (3, S, S)
    return {"rgb": np.ascontiguousarray(img, dtype=np.float32), "points": points,
            "choose": remap_choose(choose, side, img_size), "raw_choose": choose.astype(np.int64),
            "sel": sel, "window": crop.window.copy()}


def crop_inputs(rgb: np.ndarray, depth: np.ndarray, inst_mask: np.ndarray, bbox: np.ndarray,
                K: tuple[float, float, float, float], img_size: int, n_pts: int, rng: np.random.Generator | None,
                augment: bool, reject_frayed: bool = False) -> dict[str, np.ndarray] | None:
    """The network inputs of one instance given its mask (H, W) bool and box; None below 64 pixels.

    Returns rgb (3, S, S) normalised, points (N, 3) metres, choose (N,) into the resized crop,
    raw_choose (N,) into the crop, and the crop window (``crop_instance`` then ``crop_sample``).
    """
    crop = crop_instance(rgb, depth, inst_mask, bbox, img_size, reject_frayed)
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


def decode_instance(frame: Frame, idx: int, img_size: int, coord_bgr: np.ndarray | None = None,
                    reject_frayed: bool = False) -> Instance | None:
    """Instance ``idx`` of ``frame`` (label order), or None when it has fewer than 64 valid pixels.

    coord_bgr: the raw coord image (H, W, 3) uint8 BGR when the caller has it; else frame.coord is kept.
    reject_frayed: the mask's frayed edge left out (``crop_instance``).
    """
    lab = frame.label
    inst_id = int(lab["instance_ids"][idx])
    crop = crop_instance(frame.rgb, frame.depth, frame.mask == inst_id, lab["bboxes"][idx], img_size, reject_frayed)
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
                    hidden_mugs_symmetric: bool = False, colour: float = 0.0,
                    backdrop: float = 0.0) -> dict[str, np.ndarray]:
    """SPD's training / evaluation sample drawn from a decoded instance (see the module docstring); ``colour``
    and ``backdrop``: the probabilities of a real camera's colour effects and of another scene around the
    object (training)."""
    smp = crop_sample(inst.crop, source.K, n_pts, rng, augment, colour, backdrop)
    smp.pop("window")
    sel = smp.pop("sel")
    coord = inst.coord[sel]
    nocs = (decode_coord(coord[:, None, :])[:, 0, :] if coord.dtype == np.uint8 else coord).astype(np.float32)
    points = smp["points"]
    cat, s, R, t = inst.cat, inst.scale, inst.rotation, inst.translation
    if inst.model not in source.models:
        raise UserError(f"model '{inst.model}' of a label is not in the object models of {source.name}")
    model = np.asarray(source.models[inst.model], dtype=np.float32)
    category = source.categories.categories[cat]
    if category.name == "mug":  # the label is in the mug frame already; the coord map is not
        if inst.model not in source.mug_meta:
            raise UserError(f"mug model '{inst.model}' is not in the mug meta of {source.name}")
        T0, s0 = source.mug_meta[inst.model]
        nocs = to_mug_frame(nocs, T0, s0)
    if augment:
        shift = rng.uniform(-0.01, 0.01, 3)
        points = points + shift.astype(np.float32)
        t = t + shift
        points = points + np.clip(0.001 * rng.standard_normal(points.shape), -0.005, 0.005).astype(np.float32)
    folds = category.symmetry.folds
    if hidden_mugs_symmetric and category.hidden_symmetric and not inst.handle_visible:
        folds = 0
    if folds != 1:
        S = target_symmetry(R, folds)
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
                 hidden_mugs_symmetric: bool = False, reject_frayed: bool = False) -> dict[str, np.ndarray] | None:
    """The SPD sample of instance ``idx`` of ``frame``; None when it has < 64 valid pixels.

    With ``augment`` False and ``rng`` None the sample is deterministic (evaluation).
    """
    inst = decode_instance(frame, idx, img_size, frame.coord_bgr, reject_frayed)
    return None if inst is None else instance_sample(inst, source, priors, n_pts, rng, augment, hidden_mugs_symmetric)
