"""One frame in the NOCS / CAMERA on-disk layout: writing it atomically, and a reader written to
the format (docs/format.md) that also reads CAMERA's and REAL275's own files.

Layout: the frame with index i of a split lives at ``<root>/<split>/<i // 10:05d>/<i % 10:04d>``
(the "prefix"); its files are ``<prefix>_<suffix>``:

    _color.png     8-bit RGB (stored by OpenCV: BGR in memory, RGB in the PNG)
    _depth.png     uint16 millimetres, 0 = no reading (objects and background)
    _mask.png      8-bit instance ids, 255 = background
    _coord.png     8-bit NOCS map: (x + 0.5, y + 0.5, 1 - (z + 0.5)) * 255 as RGB, 0 off-instance
    _meta.txt      ``inst_id class_id synset model_id`` per visible instance (distractors: class 0)
    _gt_info.json  per object: BOP's scene_gt_info (px_count_all / visib / valid, visib_fract,
                   bbox_obj, bbox_visib) plus frame flags (SPD rules, placement retries)
    _nocs.npy      optional: (H, W, 3) float32 NOCS, NaN off-instance (lossless)
    _depth_clean.png  optional: exact uint16 mm depth when sensor noise is on
    _label.pkl     SPD's label keys (written last: it completes the frame); mug poses in SPD's mug
                   frame, everything else in the plain NOCS frame (datagen/labels.py)

Units: metres in memory, millimetres on disk. NOCS coordinates are in [-0.5, 0.5].

Atomicity: every file of a frame is written under a temporary name in the frame's folder, then
renamed, the label last; a frame is complete when all its files exist (``is_frame_complete``),
so an interrupted write leaves an incomplete frame that a re-run renders again.
"""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from common import safe_pickle
from common.errors import UserError
from common.fileio import ensure_dir

FORMAT = "datagen-nocs/2"  # dataset.json's format: 2 = mug labels in SPD's mug frame (1: plain NOCS frame)
FRAMES_PER_FOLDER = 10
BASE_FILES = ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "gt_info.json")
LABEL_FILE = "label.pkl"
FLOAT_NOCS_FILE = "nocs.npy"
CLEAN_DEPTH_FILE = "depth_clean.png"
BACKGROUND_ID = 255
COMPOSED_DEPTH_NONE = 32001  # CAMERA's composed 3-channel depth: this value = no reading


def frame_name(split: str, index: int) -> str:
    """The prefix of frame ``index`` relative to the dataset root: ``<split>/<scene:05d>/<frame:04d>``."""
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    return f"{split}/{index // FRAMES_PER_FOLDER:05d}/{index % FRAMES_PER_FOLDER:04d}"


def frame_prefix(root: str | Path, split: str, index: int) -> Path:
    return Path(root) / frame_name(split, index)


def frame_files(prefix: str | Path, extras: tuple[str, ...] = ()) -> list[Path]:
    """Every file of a frame, the label last. extras: optional suffixes (FLOAT_NOCS_FILE, ...)."""
    prefix = Path(prefix)
    return [Path(f"{prefix}_{s}") for s in (*BASE_FILES, *extras, LABEL_FILE)]


def is_frame_complete(prefix: str | Path, extras: tuple[str, ...] = ()) -> bool:
    return all(p.is_file() for p in frame_files(prefix, extras))


# ---------------------------------------------------------------------------------------------
# Encodings


def encode_coord(nocs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The coord-file encoding in RGB order: (x + .5, y + .5, 1 - (z + .5)) * 255, rounded; 0 where not valid.

    nocs: (H, W, 3) float NOCS in [-0.5, 0.5]; valid: (H, W) bool. Returns (H, W, 3) uint8.
    """
    nocs = np.asarray(nocs)
    if nocs.ndim != 3 or nocs.shape[2] != 3 or np.shape(valid) != nocs.shape[:2]:
        raise ValueError(f"nocs must be (H, W, 3) and valid (H, W), got {nocs.shape} and {np.shape(valid)}")
    enc = np.stack([nocs[..., 0] + 0.5, nocs[..., 1] + 0.5, 0.5 - nocs[..., 2]], -1)
    out = np.clip(np.round(enc * 255.0), 0, 255).astype(np.uint8)
    out[~np.asarray(valid, dtype=bool)] = 0
    return out


def decode_coord(coord_bgr: np.ndarray) -> np.ndarray:
    """NOCS (H, W, 3) float32 in [-0.5, 0.5] from a coord image as cv2.imread returns it (BGR, uint8)."""
    c = np.asarray(coord_bgr)
    if c.ndim != 3 or c.shape[2] < 3 or c.dtype != np.uint8:
        raise ValueError(f"coord image must be (H, W, 3) uint8 (BGR), got {c.shape} {c.dtype}")
    rgb = c[:, :, (2, 1, 0)].astype(np.float32) / 255.0
    rgb[:, :, 2] = 1.0 - rgb[:, :, 2]
    return rgb - 0.5


def decode_depth(raw: np.ndarray) -> np.ndarray:
    """Depth (H, W) uint16 mm, 0 = no reading, from an image as cv2.imread(path, -1) returns it.

    Accepts uint16 single-channel depth (REAL275, this project) and CAMERA's composed 3-channel
    depth (NOCS's ``load_depth``: channel 1 * 256 + channel 2 of the BGR array, 32001 = none).
    """
    d = np.asarray(raw)
    if d.ndim == 2:
        if d.dtype not in (np.uint16, np.uint8):
            raise ValueError(f"single-channel depth must be uint16 (mm), got {d.dtype}")
        return d.astype(np.uint16)
    if d.ndim == 3 and d.shape[2] >= 3:
        d16 = d[:, :, 1].astype(np.uint32) * 256 + d[:, :, 2].astype(np.uint32)
        d16[d16 == COMPOSED_DEPTH_NONE] = 0
        return np.minimum(d16, 65535).astype(np.uint16)
    raise ValueError(f"depth image must be (H, W) or (H, W, 3), got {d.shape}")


def png_bytes(img: np.ndarray, compression: int = 1, rle: bool = False) -> bytes:
    """Lossless PNG bytes; ``rle`` (zlib's run-length strategy) is faster and smaller for images with
    flat regions or noise (colour, coord, mask), the default strategy better for smooth depth."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]
    if rle:
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    ok, buf = cv2.imencode(".png", img, params)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres (H, W) -> uint16 millimetres (rounded; 0 stays 0, beyond 65.535 m clips)."""
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {d.shape}")
    return np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)


# ---------------------------------------------------------------------------------------------
# Writing


@dataclass
class FrameData:
    """One frame's content, ready to write."""

    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth_mm: np.ndarray  # (H, W) uint16
    mask: np.ndarray  # (H, W) uint8, 255 = background
    coord: np.ndarray  # (H, W, 3) uint8 RGB coord encoding
    meta: list[tuple[int, int, str, str]]  # (inst_id, class_id, synset, model_id)
    label: dict
    gt_info: dict
    nocs_float: np.ndarray | None = None  # (H, W, 3) float32, NaN off-instance
    depth_clean_mm: np.ndarray | None = None  # (H, W) uint16

    def __post_init__(self) -> None:
        h, w = self.mask.shape[:2]
        checks = [("color", self.color, (h, w, 3), np.uint8), ("depth_mm", self.depth_mm, (h, w), np.uint16),
                  ("mask", self.mask, (h, w), np.uint8), ("coord", self.coord, (h, w, 3), np.uint8)]
        if self.nocs_float is not None:
            checks.append(("nocs_float", self.nocs_float, (h, w, 3), np.float32))
        if self.depth_clean_mm is not None:
            checks.append(("depth_clean_mm", self.depth_clean_mm, (h, w), np.uint16))
        for name, a, shape, dtype in checks:
            if a.shape != shape or a.dtype != dtype:
                raise ValueError(f"{name} must be {shape} {np.dtype(dtype).name}, got {a.shape} {a.dtype}")

    @property
    def extras(self) -> tuple[str, ...]:
        out = []
        if self.nocs_float is not None:
            out.append(FLOAT_NOCS_FILE)
        if self.depth_clean_mm is not None:
            out.append(CLEAN_DEPTH_FILE)
        return tuple(out)


def _npy_bytes(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def encode_frame(frame: FrameData, png_compression: int = 1) -> dict[str, bytes]:
    """The bytes of every file of a frame, keyed by suffix (insertion order: the label last)."""
    files = {
        **encode_frame_images(frame, png_compression),
        "mask.png": png_bytes(frame.mask, png_compression, rle=True),
        "coord.png": png_bytes(frame.coord[:, :, ::-1], png_compression, rle=True),
        "meta.txt": "".join(f"{i} {c} {s} {m}\n" for i, c, s, m in frame.meta).encode(),
        "gt_info.json": (json.dumps(frame.gt_info, indent=1, sort_keys=True) + "\n").encode(),
    }
    if frame.nocs_float is not None:
        files[FLOAT_NOCS_FILE] = _npy_bytes(frame.nocs_float)
    if frame.depth_clean_mm is not None:
        files[CLEAN_DEPTH_FILE] = png_bytes(frame.depth_clean_mm, png_compression)
    # protocol 2: readable by the Python 2 NOCS tools as well as by SPD's code
    files[LABEL_FILE] = pickle.dumps(frame.label, protocol=2)
    return files


def encode_frame_images(frame: FrameData, png_compression: int = 1) -> dict[str, bytes]:
    """The colour and depth files of a frame alone, the same bytes as ``encode_frame``'s."""
    return {"color.png": png_bytes(frame.color[:, :, ::-1], png_compression, rle=True),
            "depth.png": png_bytes(frame.depth_mm, png_compression)}


def remove_temporaries(prefix: str | Path) -> int:
    """Deletes temporary files an interrupted write of this frame left behind; returns how many."""
    prefix = Path(prefix)
    if not prefix.parent.is_dir():
        return 0
    n = 0
    for p in prefix.parent.glob(f".{prefix.name}_*.tmp"):
        p.unlink(missing_ok=True)
        n += 1
    return n


def write_encoded(prefix: str | Path, files: dict[str, bytes]) -> None:
    """Writes encoded files under temporary names, then renames them, ``label.pkl`` last."""
    prefix = Path(prefix)
    if LABEL_FILE not in files:
        raise ValueError(f"files must include {LABEL_FILE}")
    ensure_dir(prefix.parent)
    order = [s for s in files if s != LABEL_FILE] + [LABEL_FILE]
    final = Path(f"{prefix}_{LABEL_FILE}")
    final.unlink(missing_ok=True)  # an old label would mark a half-rewritten frame complete
    tmps = []
    try:
        for s in order:
            tmp = prefix.parent / f".{prefix.name}_{s}.{os.getpid()}.tmp"
            tmp.write_bytes(files[s])
            tmps.append((tmp, Path(f"{prefix}_{s}")))
        for tmp, dst in tmps:
            os.replace(tmp, dst)
    except BaseException:
        for tmp, _ in tmps:
            tmp.unlink(missing_ok=True)
        raise


def write_frame(prefix: str | Path, frame: FrameData, png_compression: int = 1) -> None:
    """Writes one frame atomically (see the module docstring)."""
    write_encoded(prefix, encode_frame(frame, png_compression))


# ---------------------------------------------------------------------------------------------
# Reading (to the spec; also reads CAMERA25 / REAL275 frames)


def _imread(path: Path, flags: int) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise UserError(f"image missing or unreadable: {path}")
    return img


def read_color(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB."""
    return np.ascontiguousarray(_imread(Path(path), cv2.IMREAD_COLOR)[:, :, ::-1])


def read_depth(path: str | Path) -> np.ndarray:
    """(H, W) uint16 millimetres, 0 = no reading; uint16 or CAMERA's composed 3-channel encoding."""
    return decode_depth(_imread(Path(path), cv2.IMREAD_UNCHANGED))


def read_mask(path: str | Path) -> np.ndarray:
    """(H, W) uint8 instance ids, 255 = background (channel 2 of a 3-channel file, as SPD reads it)."""
    m = _imread(Path(path), cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = m[:, :, 2]
    return m.astype(np.uint8)


def read_coord(path: str | Path) -> np.ndarray:
    """(H, W, 3) float32 NOCS in [-0.5, 0.5] (meaningless off-instance)."""
    return decode_coord(read_coord_bgr(path))


def read_coord_bgr(path: str | Path) -> np.ndarray:
    """The coord image as stored, (H, W, 3) uint8 BGR (``decode_coord`` gives NOCS)."""
    return _imread(Path(path), cv2.IMREAD_COLOR)


@dataclass(frozen=True)
class MetaLine:
    inst_id: int
    class_id: int
    synset: str | None  # None for REAL's 3-field lines
    model_id: str


def read_meta(path: str | Path) -> list[MetaLine]:
    """The instance lines of a _meta.txt: CAMERA's 4 fields or REAL's 3 (``inst_id class_id model``)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"meta file missing: {path}")
    out = []
    for k, line in enumerate(path.read_text().splitlines()):
        f = line.split()
        if not f:
            continue
        if len(f) not in (3, 4):
            raise UserError(f"{path}:{k + 1}: expected 'inst_id class_id [synset] model_id', got {line!r}")
        try:
            inst, cls = int(f[0]), int(f[1])
        except ValueError:
            raise UserError(f"{path}:{k + 1}: ids must be integers, got {line!r}") from None
        out.append(MetaLine(inst, cls, f[2] if len(f) == 4 else None, f[-1]))
    return out


def read_label(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"label file missing: {path}")
    return safe_pickle.load(path)  # plain data only: a file from others never runs code


def read_gt_info(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"gt_info file missing: {path}")
    return json.loads(path.read_text())


@dataclass
class LoadedFrame:
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth_mm: np.ndarray  # (H, W) uint16
    mask: np.ndarray  # (H, W) uint8
    nocs: np.ndarray  # (H, W, 3) float32 decoded coord
    meta: list[MetaLine]
    label: dict | None  # None where the frame has no _label.pkl (raw CAMERA / REAL data)
    gt_info: dict | None


def load_frame(prefix: str | Path) -> LoadedFrame:
    """Reads a frame by its prefix; the label and gt_info are optional (raw NOCS data has neither)."""
    prefix = str(prefix)
    label = Path(prefix + "_" + LABEL_FILE)
    info = Path(prefix + "_gt_info.json")
    return LoadedFrame(read_color(prefix + "_color.png"), read_depth(prefix + "_depth.png"),
                       read_mask(prefix + "_mask.png"), read_coord(prefix + "_coord.png"),
                       read_meta(prefix + "_meta.txt"), read_label(label) if label.is_file() else None,
                       read_gt_info(info) if info.is_file() else None)


def back_project(depth_mm: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (H, W, 3) metres from depth (H, W) mm: z = d / 1000, x = (u - cx) z / fx, ..."""
    d = np.asarray(depth_mm)
    K = np.asarray(K, dtype=np.float64)
    if d.ndim != 2 or K.shape != (3, 3):
        raise ValueError(f"depth must be (H, W) and K (3, 3), got {d.shape} and {K.shape}")
    z = d.astype(np.float64) / 1000.0
    v, u = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)
