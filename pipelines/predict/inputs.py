"""A user's RGB-D frames as ``pipeline predict`` reads them: where they are, their intrinsics, their pixels.

Frames: a folder searched recursively for ``<prefix>_color.png`` with ``<prefix>_depth.png`` beside it
(NOCS layout; depth uint16 or CAMERA's composed 3-channel encoding, as the loaders read it), or one colour
image with ``--depth``. Depth is in millimetres unless ``depth_scale`` (millimetres per depth unit) says
otherwise. Intrinsics: ``--intrinsics FILE.json`` (fx, fy, cx, cy, optionally width and height) or the four
flags, else ``intrinsics.json`` at the input's root (the project's datasets have one); none is an error.
Every bad input is one line naming the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from common.errors import UserError
from datagen.nocs_io import decode_depth


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None  # when the file names the image size
    height: int | None = None
    source: str = "flags"

    @property
    def K(self) -> tuple[float, float, float, float]:
        return (self.fx, self.fy, self.cx, self.cy)

    def check(self, height: int, width: int, what: str) -> None:
        """The intrinsics must fit an image of this size: one line naming ``what`` when not."""
        if self.width is not None and (self.width, self.height) != (width, height):
            raise UserError(f"{what}: the image is {width} x {height} but the intrinsics ({self.source}) are for "
                            f"{self.width} x {self.height}")
        if not (0 < self.cx < width and 0 < self.cy < height):
            raise UserError(f"{what}: principal point ({self.cx}, {self.cy}) of the intrinsics ({self.source}) lies "
                            f"outside the {width} x {height} image")


def read_intrinsics(path: str | Path) -> Intrinsics:
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        vals = {k: float(d[k]) for k in ("fx", "fy", "cx", "cy")}
    except FileNotFoundError:
        raise UserError(f"intrinsics file not found: {path}") from None
    except (ValueError, KeyError, TypeError):
        raise UserError(f"{path}: intrinsics must be JSON with numbers fx, fy, cx, cy (and optionally width, "
                        f"height)") from None
    if vals["fx"] <= 0 or vals["fy"] <= 0:
        raise UserError(f"{path}: fx and fy must be positive")
    size = (int(d["width"]), int(d["height"])) if "width" in d and "height" in d else (None, None)
    return Intrinsics(**vals, width=size[0], height=size[1], source=str(path))


def resolve_intrinsics(input_root: Path, file: str | None, flags: tuple | None) -> Intrinsics:
    if file:
        return read_intrinsics(file)
    if flags is not None and any(v is not None for v in flags):
        if any(v is None for v in flags):
            raise UserError("give all four of --fx --fy --cx --cy (or --intrinsics FILE.json)")
        if flags[0] <= 0 or flags[1] <= 0:
            raise UserError("--fx and --fy must be positive")
        return Intrinsics(*map(float, flags))
    found = input_root / "intrinsics.json"
    if found.is_file():
        return read_intrinsics(found)
    raise UserError(f"no intrinsics: {found} does not exist; give --intrinsics FILE.json or --fx --fy --cx --cy")


@dataclass(frozen=True)
class FrameInput:
    name: str  # the prefix relative to the input's root
    color: Path
    depth: Path | None  # None: missing


def find_frames(path: str | Path, depth: str | None = None) -> tuple[Path, list[FrameInput]]:
    """(the input's root, its frames): a folder searched recursively, or one colour image with ``depth``."""
    path = Path(path)
    if path.is_file():
        if depth is None:
            raise UserError(f"{path} is one image: give its depth with --depth FILE")
        if not Path(depth).is_file():
            raise UserError(f"depth file not found: {depth}")
        name = path.name[: -len("_color.png")] if path.name.endswith("_color.png") else path.stem
        return path.parent, [FrameInput(name, path, Path(depth))]
    if not path.is_dir():
        raise UserError(f"input not found: {path}")
    if depth is not None:
        raise UserError("--depth goes with one colour image as --input, not a folder")
    frames = []
    for c in sorted(path.rglob("*_color.png")):
        prefix = str(c)[: -len("_color.png")]
        d = Path(prefix + "_depth.png")
        frames.append(FrameInput(str(Path(prefix).relative_to(path)), c, d if d.is_file() else None))
    if not frames:
        raise UserError(f"no <prefix>_color.png under {path}")
    return path, frames


def load_rgbd(frame: FrameInput, depth_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB and (H, W) uint16 millimetres; UserError naming the file for every bad input."""
    if frame.depth is None:
        raise UserError(f"depth file missing for {frame.color} (expected {frame.name}_depth.png beside it)")
    bgr = cv2.imread(str(frame.color), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError(f"colour image unreadable: {frame.color}")
    raw = cv2.imread(str(frame.depth), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise UserError(f"depth image unreadable: {frame.depth}")
    if not (raw.dtype == np.uint16 and raw.ndim == 2) and not (raw.ndim == 3 and raw.dtype == np.uint8):
        raise UserError(f"{frame.depth}: depth must be 16-bit single-channel (or CAMERA's composed 3-channel), "
                        f"got {raw.dtype} with {1 if raw.ndim == 2 else raw.shape[2]} channel(s)")
    depth = decode_depth(raw)
    if depth.shape != bgr.shape[:2]:
        raise UserError(f"{frame.depth}: depth is {depth.shape[1]} x {depth.shape[0]} but the colour image is "
                        f"{bgr.shape[1]} x {bgr.shape[0]}")
    if not depth.any():
        raise UserError(f"{frame.depth}: depth is zero everywhere")
    if depth_scale != 1.0:
        depth = np.clip(np.round(depth.astype(np.float64) * depth_scale), 0, 65535).astype(np.uint16)
    return np.ascontiguousarray(bgr[:, :, ::-1]), depth
