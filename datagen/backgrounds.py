"""Backgrounds: the synthetic room (walls, floor, table, clutter, procedural textures) and the
folders of user images that CAMERA-style compositing draws from.

World frame (shared with scene.py): z up, metres, the support surface (table top or floor) is
the plane z = 0 and its rectangle is centred at the origin. Props are primitives (distractors.py)
placed by ``world_T_prop``; a prop's local frame is y up, so an upright prop carries the
rotation ``R_UP`` (local y -> world z).

Room clutter stands on the floor farther from the support's centre than any camera position,
so that nothing but objects and distractors can come between the camera and the support.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from common.errors import UserError
from datagen.distractors import Material, check_dims, random_colour

# local y (up in the NOCS / primitive convention) -> world z; local z -> world -y
R_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
TEXTURE_SIZE = 128
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True, eq=False)
class Prop:
    """A static piece of the background: a primitive placed in the world."""

    name: str
    shape: str
    dims: tuple[float, ...]
    world_T_prop: np.ndarray  # (4, 4) rigid
    material: Material

    def __post_init__(self) -> None:
        check_dims(self.shape, tuple(self.dims))
        if np.shape(self.world_T_prop) != (4, 4):
            raise ValueError(f"world_T_prop must be (4, 4), got {np.shape(self.world_T_prop)}")


def rigid(R: np.ndarray, t: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """The (4, 4) transform [R | t] from R (3, 3) and t (3,)."""
    if np.shape(R) != (3, 3) or np.shape(t) != (3,):
        raise ValueError(f"R must be (3, 3) and t (3,), got {np.shape(R)} and {np.shape(t)}")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Procedural textures and materials


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Tileable value noise in [0, 1]: a random (cells, cells) grid, bicubically upsampled. (size, size)."""
    grid = rng.random((cells, cells)).astype(np.float32)
    tiled = np.tile(grid, (3, 3))
    up = cv2.resize(tiled, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
    out = up[size:2 * size, size:2 * size]
    return np.clip((out - out.min()) / max(float(np.ptp(out)), 1e-6), 0.0, 1.0)


def make_texture(rng: np.random.Generator, size: int = TEXTURE_SIZE) -> np.ndarray:
    """A tileable procedural texture: checker, stripes (wood-like), tiles, blotches or speckle.

    Returns (size, size, 3) uint8 sRGB.
    """
    if size < 8:
        raise ValueError(f"size must be >= 8, got {size}")
    kind = ("checker", "stripes", "tiles", "blotches", "speckle")[int(rng.integers(5))]
    c1 = np.array(random_colour(rng)) ** (1 / 2.2)
    c2 = np.clip(c1 * rng.uniform(0.4, 1.6) + rng.normal(0, 0.1, 3), 0, 1)
    y, x = np.mgrid[0:size, 0:size] / size
    if kind == "checker":
        n = int(rng.choice([2, 4, 8]))
        t = ((np.floor(x * n) + np.floor(y * n)) % 2).astype(np.float32)
    elif kind == "stripes":
        n = int(rng.choice([3, 5, 8, 12]))
        warp = _smooth_noise(rng, size, 4) * rng.uniform(0.5, 2.0)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (n * y + warp))
    elif kind == "tiles":
        n = int(rng.choice([2, 4, 6]))
        fx, fy = (x * n) % 1, (y * n) % 1
        grout = rng.uniform(0.03, 0.08)
        t = ((fx < grout) | (fy < grout)).astype(np.float32)
        t = 0.15 * _smooth_noise(rng, size, 8) + 0.85 * t
    elif kind == "blotches":
        t = _smooth_noise(rng, size, int(rng.choice([4, 8, 16])))
    else:
        t = 0.6 * _smooth_noise(rng, size, 16) + 0.4 * rng.random((size, size))
    img = c1[None, None, :] * (1 - t[..., None]) + c2[None, None, :] * t[..., None]
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def sample_material(rng: np.random.Generator, textured_probability: float,
                    texture_scale: tuple[float, float] = (0.2, 0.8)) -> Material:
    """A random matte-to-glossy material, textured with probability ``textured_probability``."""
    if not 0 <= textured_probability <= 1:
        raise ValueError(f"textured_probability must be in [0, 1], got {textured_probability}")
    textured = rng.random() < textured_probability
    texture = make_texture(rng) if textured else None
    colour = (1.0, 1.0, 1.0) if textured else random_colour(rng)
    return Material(base_color=colour, metallic=float(rng.choice([0.0, 0.0, 0.0, 0.3])),
                    roughness=float(rng.uniform(0.35, 1.0)), texture=texture,
                    texture_scale=float(rng.uniform(*texture_scale)))


# ---------------------------------------------------------------------------------------------
# The room


def sample_room(rng: np.random.Generator, support: str, support_size: tuple[float, float],
                room_size: tuple[float, float], clutter: tuple[int, int], clutter_radius: float,
                textured_probability: float) -> list[Prop]:
    """Floor, four walls, ceiling, the table (``support == "table"``) and clutter on the floor.

    The support's top is z = 0; in table mode the floor lies a table height below it. Clutter
    stands at a horizontal distance >= ``clutter_radius`` from the origin.
    """
    if support not in ("table", "floor"):
        raise ValueError(f"support must be 'table' or 'floor', got {support!r}")
    sx, sy = support_size
    side = float(rng.uniform(*room_size))
    if side / 2 < clutter_radius + 0.3:
        raise ValueError(f"room side {side:.2f} m leaves no space for clutter beyond {clutter_radius:.2f} m")
    wall_h = float(rng.uniform(2.6, 3.2))
    floor_z = -float(rng.uniform(0.65, 0.8)) if support == "table" else 0.0
    props: list[Prop] = []
    t = 0.1  # wall thickness
    floor_mat = sample_material(rng, textured_probability)
    props.append(Prop("floor", "box", (side, t, side), rigid(R_UP, (0, 0, floor_z - t / 2)), floor_mat))
    props.append(Prop("ceiling", "box", (side, t, side), rigid(R_UP, (0, 0, floor_z + wall_h + t / 2)),
                      sample_material(rng, 0.0)))
    wall_mat = sample_material(rng, textured_probability)
    for k in range(4):
        a = k * np.pi / 2
        R = rot_z(a) @ R_UP
        centre = rot_z(a) @ np.array([side / 2 + t / 2, 0.0, 0.0]) + [0, 0, floor_z + wall_h / 2]
        mat = wall_mat if rng.random() < 0.7 else sample_material(rng, textured_probability)
        props.append(Prop(f"wall{k}", "box", (t, wall_h, side + 2 * t), rigid(R, centre), mat))
    if support == "table":
        thick = float(rng.uniform(0.025, 0.05))
        # the table top is a bit larger than the placement area
        tx, ty = sx + float(rng.uniform(0.05, 0.3)), sy + float(rng.uniform(0.05, 0.3))
        props.append(Prop("table", "box", (tx, thick, ty), rigid(R_UP, (0, 0, -thick / 2)),
                          sample_material(rng, textured_probability)))
        leg_mat = sample_material(rng, 0.0)
        leg_h = -floor_z - thick
        w = float(rng.uniform(0.04, 0.07))
        for i, (px, py) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            c = (px * (tx / 2 - w), py * (ty / 2 - w), floor_z + leg_h / 2)
            props.append(Prop(f"leg{i}", "box", (w, leg_h, w), rigid(R_UP, c), leg_mat))
    n = int(rng.integers(clutter[0], clutter[1] + 1))
    for i in range(n):
        shape = "box" if rng.random() < 0.7 else "cylinder"
        if shape == "box":
            dims = (float(rng.uniform(0.2, 1.0)), float(rng.uniform(0.2, 1.8)), float(rng.uniform(0.2, 1.0)))
            reach = 0.5 * float(np.hypot(dims[0], dims[2]))
            height = dims[1]
        else:
            dims = (float(rng.uniform(0.1, 0.4)), float(rng.uniform(0.2, 1.5)))
            reach, height = dims[0], dims[1]
        r_max = side / 2 - reach - 0.05
        r_min = clutter_radius + reach
        if r_max <= r_min:
            continue
        # uniform in the square band between the clutter radius and the walls
        for _ in range(20):
            p = rng.uniform(-r_max, r_max, size=2)
            if np.hypot(*p) >= r_min:
                break
        else:
            continue
        R = rot_z(float(rng.uniform(0, 2 * np.pi))) @ R_UP
        props.append(Prop(f"clutter{i}", shape, dims, rigid(R, (p[0], p[1], floor_z + height / 2)),
                          sample_material(rng, textured_probability)))
    return props


# ---------------------------------------------------------------------------------------------
# User background images (CAMERA's compositing mode)


def list_backgrounds(folder: str | Path) -> list[tuple[Path, Path | None]]:
    """The (rgb, depth or None) pairs of a background folder, sorted by name.

    Depth for ``NAME.ext`` is ``NAME_depth.png`` (uint16 millimetres) when it exists; files
    ending in ``_depth.png`` are never taken as colour images.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"background image folder not found: {folder} (data.background.images)")
    pairs = []
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in IMAGE_SUFFIXES or p.stem.endswith("_depth") or p.name.startswith("."):
            continue
        d = p.with_name(p.stem + "_depth.png")
        pairs.append((p, d if d.is_file() else None))
    if not pairs:
        raise UserError(f"background image folder has no images (.png, .jpg): {folder} "
                        f"(data.background.images)")
    return pairs


def _fit(img: np.ndarray, width: int, height: int, interpolation: int) -> np.ndarray:
    """Centre-crops ``img`` to the aspect ratio width:height, then resizes it."""
    h, w = img.shape[:2]
    target = width / height
    if w / h > target:
        cw = int(round(h * target))
        x0 = (w - cw) // 2
        img = img[:, x0:x0 + cw]
    else:
        ch = int(round(w / target))
        y0 = (h - ch) // 2
        img = img[y0:y0 + ch]
    return cv2.resize(img, (width, height), interpolation=interpolation)


def load_background(rgb_path: Path, depth_path: Path | None, width: int, height: int
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """A background image fitted to the frame: RGB (H, W, 3) uint8 and depth (H, W) uint16 mm or None."""
    bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError(f"background image does not load: {rgb_path}")
    rgb = _fit(bgr[:, :, ::-1], width, height, cv2.INTER_AREA)
    depth = None
    if depth_path is not None:
        d = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if d is None or d.ndim != 2 or d.dtype != np.uint16:
            raise UserError(f"background depth must be a single-channel uint16 PNG (mm): {depth_path}")
        if d.shape[0] * bgr.shape[1] != d.shape[1] * bgr.shape[0]:
            raise UserError(f"background depth {depth_path} has size {d.shape[::-1]}, "
                            f"its image {bgr.shape[1::-1]}")
        depth = _fit(d, width, height, cv2.INTER_NEAREST)
    return np.ascontiguousarray(rgb), depth
