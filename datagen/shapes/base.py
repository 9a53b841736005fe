"""Building blocks of the procedural shapes: parts, materials, lathes, sweeps and boxes.

Every category generator returns a ``Shape``: named ``Part``s (a triangle mesh plus a PBR
material, optionally textured through per-vertex UVs) in metres with y up,
plus the sub-style and parameters it drew. Generators build in metres, so the diagonal of the
tight box is the instance's metric size (the NOCS scale). ``normalise`` then moves a shape into
the NOCS canonical frame: the tight axis-aligned box of all parts centred at the origin, its
diagonal scaled to 1.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh


@dataclass(frozen=True)
class Material:
    """PBR metallic-roughness material; ``texture`` is an (H, W, 3) uint8 image or None."""

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    metallic: float = 0.0
    roughness: float = 0.5
    texture: np.ndarray | None = None


@dataclass
class Part:
    """One mesh of a shape. ``uv`` is (V, 2) when the material has a texture ([0, 1] spans it once, repeating
    outside); ``colors`` (V, 4) uint8 vertex colours multiply the material's colour."""

    name: str
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside
    material: Material
    uv: np.ndarray | None = None
    closed: bool = True  # whether the part is expected to be watertight (after merging seams)
    colors: np.ndarray | None = None
    double_sided: bool = False  # an open surface: rendered from both sides


@dataclass
class Shape:
    category: str
    style: str
    parts: list[Part]  # built in metres: the tight box diagonal is the instance's NOCS scale
    params: dict[str, Any] = field(default_factory=dict)
    # Mug only: x of the body's symmetry axis in the generator frame (before normalisation).
    body_axis_x: float | None = None


# ---------------------------------------------------------------------------------------------
# Surfaces of revolution


def lathe(profile: np.ndarray, segments: int = 48, v_coords: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Revolves a profile about the y axis.

    profile: (P, 2) points (r, y), r >= 0, ordered so that the outward normal is on the left
    when walking along it (e.g. bottom centre -> outer wall -> top). Endpoints with r == 0 become
    poles, so a profile that starts and ends on the axis gives a closed surface.
    Returns vertices (V, 3), faces (F, 3) and uv (V, 2): u around the axis (a seam column is
    duplicated at u = 1), v along the profile (arc length, or ``v_coords`` if given).
    """
    profile = np.asarray(profile, dtype=np.float64)
    if profile.ndim != 2 or profile.shape[1] != 2 or len(profile) < 2:
        raise ValueError(f"profile must be (P, 2) with P >= 2, got {profile.shape}")
    if v_coords is None:
        seg = np.linalg.norm(np.diff(profile, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        v_coords = arc / max(arc[-1], 1e-12)
    P = len(profile)
    theta = np.linspace(0.0, 2 * np.pi, segments + 1)  # (S+1,) last column duplicates the first
    r, y = profile[:, 0], profile[:, 1]
    # x = r cos, z = -r sin: walking the profile upwards with increasing theta gives outward normals
    X = r[:, None] * np.cos(theta)[None, :]
    Z = -r[:, None] * np.sin(theta)[None, :]
    Y = np.repeat(y[:, None], segments + 1, axis=1)
    verts = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)  # (P * (S+1), 3)
    U, Vv = np.meshgrid(theta / (2 * np.pi), v_coords, indexing="xy")
    uv = np.stack([U, Vv], axis=-1).reshape(-1, 2)
    idx = np.arange(P * (segments + 1)).reshape(P, segments + 1)
    faces = []
    for i in range(P - 1):
        a, b = idx[i, :-1], idx[i, 1:]
        c, d = idx[i + 1, :-1], idx[i + 1, 1:]
        if r[i] == 0:  # pole at the start of the ring pair
            faces.append(np.stack([a, d, c], axis=1))
        elif r[i + 1] == 0:
            faces.append(np.stack([a, b, c], axis=1))
        else:
            faces.append(np.stack([a, b, d], axis=1))
            faces.append(np.stack([a, d, c], axis=1))
    return verts, np.concatenate(faces).astype(np.int64), uv


def tube_sweep(path: np.ndarray, radii: np.ndarray | float, sections: int = 16,
               section_scale: tuple[float, float] = (1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube along an open path (K, 3), capped at both ends (for handles, straps, grips).

    ``section_scale`` stretches the (elliptic) cross-section along the path's normal and binormal.
    """
    path = np.asarray(path, dtype=np.float64)
    K = len(path)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (K,))
    tang = np.gradient(path, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    # Rotation-minimising frame by double reflection would be overkill: paths here are planar.
    ref = np.array([0.0, 0.0, 1.0])
    if np.abs(tang @ ref).max() > 0.99:
        ref = np.array([1.0, 0.0, 0.0])
    nrm = np.cross(tang, ref)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    bin_ = np.cross(tang, nrm)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ca, sa = np.cos(ang) * section_scale[0], np.sin(ang) * section_scale[1]
    ring = (path[:, None, :] + radii[:, None, None]
            * (ca[None, :, None] * nrm[:, None, :] + sa[None, :, None] * bin_[:, None, :]))  # (K, S, 3)
    verts = np.concatenate([ring.reshape(-1, 3), path[[0]], path[[-1]]])
    idx = np.arange(K * sections).reshape(K, sections)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.stack([idx[:-1], idx[1:], nxt[1:]], -1).reshape(-1, 3),
             np.stack([idx[:-1], nxt[1:], nxt[:-1]], -1).reshape(-1, 3)]
    c0, c1 = K * sections, K * sections + 1
    faces.append(np.stack([np.full(sections, c0), nxt[0], idx[0]], -1))
    faces.append(np.stack([np.full(sections, c1), idx[-1], nxt[-1]], -1))
    faces = np.concatenate(faces).astype(np.int64)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    if mesh.volume < 0:
        faces = faces[:, ::-1]
    return verts, faces


def rounded_box(extents: tuple[float, float, float], radius: float = 0.0, segments: int = 4
                ) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box centred at the origin, its edges rounded with ``radius`` (closed)."""
    ex = np.asarray(extents, dtype=np.float64)
    radius = float(min(radius, 0.49 * ex.min()))
    if radius <= 0:
        m = trimesh.creation.box(extents=ex)
        return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    core = trimesh.creation.box(extents=ex - 2 * radius)
    # Minkowski sum of the core with a sphere, built as the convex hull of sphere copies: exact
    # for a box, and watertight by construction.
    sph = trimesh.creation.uv_sphere(radius=radius, count=[2 * segments + 2, 4 * segments])
    pts = (core.vertices[:, None, :] + sph.vertices[None, :, :]).reshape(-1, 3)
    hull = trimesh.convex.convex_hull(pts)
    return np.asarray(hull.vertices), np.asarray(hull.faces, dtype=np.int64)


def box_uv(vertices: np.ndarray, axis_u: int, axis_v: int) -> np.ndarray:
    """Planar UVs: the box's extent along ``axis_u`` / ``axis_v`` mapped to [0, 1]."""
    lo, hi = vertices.min(0), vertices.max(0)
    span = np.maximum(hi - lo, 1e-12)
    return np.stack([(vertices[:, axis_u] - lo[axis_u]) / span[axis_u],
                     (vertices[:, axis_v] - lo[axis_v]) / span[axis_v]], axis=1)


def transform(vertices: np.ndarray, rot: np.ndarray | None = None, trans=(0.0, 0.0, 0.0)) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    if rot is not None:
        v = v @ np.asarray(rot).T
    return v + np.asarray(trans, dtype=np.float64)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# ---------------------------------------------------------------------------------------------
# Normalisation into the NOCS frame


def bounds(parts: list[Part]) -> tuple[np.ndarray, np.ndarray]:
    allv = np.concatenate([p.vertices for p in parts])
    return allv.min(0), allv.max(0)


def normalise(shape: Shape) -> tuple[Shape, np.ndarray, float]:
    """Centres the tight box of ``shape`` at the origin and scales its diagonal to 1.

    Returns the normalised shape, the centre that was subtracted and the factor applied
    (1 / factor is the metric diagonal when the shape was built in metres).
    """
    lo, hi = bounds(shape.parts)
    centre = (lo + hi) / 2
    factor = 1.0 / float(np.linalg.norm(hi - lo))
    parts = [dataclasses.replace(p, vertices=(p.vertices - centre) * factor) for p in shape.parts]
    axis = None if shape.body_axis_x is None else (shape.body_axis_x - centre[0]) * factor
    out = Shape(shape.category, shape.style, parts, dict(shape.params), axis)
    return out, centre, factor


def make_part(name: str, vertices: np.ndarray, faces: np.ndarray, material: Material,
              uv: np.ndarray | None = None, closed: bool = True) -> Part:
    """A part whose faces are oriented outwards (checked on the seam-merged closed surface)."""
    if closed:
        merged = trimesh.Trimesh(vertices, faces, process=True)
        if merged.volume < 0:
            faces = faces[:, ::-1].copy()
    return Part(name, np.asarray(vertices, np.float64), np.asarray(faces, np.int64), material, uv, closed)


def lathe_part(name: str, profile: np.ndarray, material: Material, segments: int = 48,
               v_coords: np.ndarray | None = None, rot: np.ndarray | None = None,
               trans=(0.0, 0.0, 0.0)) -> Part:
    """A surface of revolution about y (then optionally rotated and moved) as an oriented part."""
    v, f, uv = lathe(profile, segments, v_coords)
    closed = bool(profile[0][0] == 0 and profile[-1][0] == 0)
    return make_part(name, transform(v, rot, trans), f, material, uv, closed)


def box_part(name: str, extents, material: Material, centre=(0.0, 0.0, 0.0), radius: float = 0.0,
             rot: np.ndarray | None = None, uv_axes: tuple[int, int] | None = None, flip_v: bool = False) -> Part:
    """A (rounded) box; with ``uv_axes`` its texture is projected along the remaining axis."""
    v, f = rounded_box(extents, radius)
    uv = None
    if uv_axes is not None:
        uv = box_uv(v, *uv_axes)
        if flip_v:
            uv[:, 1] = 1 - uv[:, 1]
    return make_part(name, transform(v, rot, centre), f, material, uv, True)


def smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def arc(centre, radius: float, a0: float, a1: float, n: int) -> np.ndarray:
    """Points on a circle in the (r, y) plane from angle a0 to a1 (radians). (n, 2)."""
    a = np.linspace(a0, a1, n)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def rounded_prism(depth: float, height: float, width: float, top_corner: float, bottom_corner: float,
                  segments: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A closed prism along x whose (z, y) cross-section is a rounded rectangle, centred at the origin.

    The top and bottom corner radii of the cross-section are given separately (each clamped so
    that the outline stays convex and simple).
    """
    top = float(min(top_corner, 0.499 * width, 0.95 * height))
    bot = float(min(bottom_corner, 0.499 * width, 0.95 * height - top))
    outline = []
    for r, sy, a0 in ((top, 1, 0.0), (top, 1, np.pi / 2), (bot, -1, np.pi), (bot, -1, 1.5 * np.pi)):
        cz = (width / 2 - r) * (1 if a0 in (0.0, 1.5 * np.pi) else -1)
        cy = sy * (height / 2 - r)
        a = np.linspace(a0, a0 + np.pi / 2, segments + 1)
        outline.append(np.stack([cz + r * np.cos(a), cy + r * np.sin(a)], 1))
    ring = np.concatenate(outline)  # (K, 2) counter-clockwise in (z, y)
    K = len(ring)
    back = np.stack([np.full(K, -depth / 2), ring[:, 1], ring[:, 0]], 1)
    front = back + np.array([depth, 0.0, 0.0])
    verts = np.concatenate([back, front, [[-depth / 2, 0.0, 0.0], [depth / 2, 0.0, 0.0]]])
    i = np.arange(K)
    j = (i + 1) % K
    side = np.concatenate([np.stack([i, j, K + j], 1), np.stack([i, K + j, K + i], 1)])
    caps = np.concatenate([np.stack([np.full(K, 2 * K), j, i], 1), np.stack([np.full(K, 2 * K + 1), K + i, K + j], 1)])
    return verts, np.concatenate([side, caps]).astype(np.int64)
