"""Procedural primitives: the class-0 distractor shapes and the meshes of every non-library object.

Distractors (class 0: "other shapes") and room props (walls, table, clutter) are primitives —
box, cylinder, cone, sphere, capsule, torus — described as plain data (``shape`` + ``dims`` in
metres + a ``Material``) and meshed on demand by ``primitive_mesh``.

Conventions. A primitive's local frame is y up with its tight box centred at the origin (the
same convention as the NOCS frame of library instances, so that the same resting rotations apply
to both). Faces are counter-clockwise seen from outside. UVs are in metres along the surface
(a material's ``texture_scale`` gives metres per texture repeat). Colours are linear RGB in
[0, 1]; textures are sRGB uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PRIMITIVES: tuple[str, ...] = ("box", "cylinder", "cone", "sphere", "capsule", "torus")
# dims per shape, metres: box (x, y, z) extents; cylinder and cone (radius, height); sphere (radius,);
# capsule (radius, length of the straight part); torus (major radius, minor radius).
_N_DIMS = {"box": 3, "cylinder": 2, "cone": 2, "sphere": 1, "capsule": 2, "torus": 2}
# Resting poses a distractor may take besides upright (its local y up): lying on its side.
CAN_LIE: frozenset[str] = frozenset({"cylinder", "capsule"})


@dataclass(frozen=True, eq=False)
class Material:
    """PBR metallic-roughness material; ``texture`` (T, T, 3) uint8 sRGB multiplies ``base_color``."""

    base_color: tuple[float, float, float]
    metallic: float = 0.0
    roughness: float = 0.7
    texture: np.ndarray | None = None
    texture_scale: float = 0.3  # metres per texture repeat

    def __post_init__(self) -> None:
        if len(self.base_color) != 3 or not all(0.0 <= c <= 1.0 for c in self.base_color):
            raise ValueError(f"base_color must be 3 values in [0, 1], got {self.base_color}")
        if self.texture is not None and (self.texture.ndim != 3 or self.texture.shape[2] != 3
                                         or self.texture.dtype != np.uint8):
            raise ValueError(f"texture must be (T, T, 3) uint8, got {self.texture.shape} "
                             f"{self.texture.dtype}")


@dataclass(frozen=True, eq=False)
class DistractorSpec:
    """A class-0 object: a primitive with a material."""

    shape: str
    dims: tuple[float, ...]
    material: Material

    def __post_init__(self) -> None:
        check_dims(self.shape, self.dims)


def check_dims(shape: str, dims: tuple[float, ...]) -> None:
    if shape not in _N_DIMS:
        raise ValueError(f"unknown primitive '{shape}' (expected one of {', '.join(PRIMITIVES)})")
    if len(dims) != _N_DIMS[shape] or not all(d > 0 for d in dims):
        raise ValueError(f"{shape} dims must be {_N_DIMS[shape]} positive numbers, got {tuple(dims)}")
    if shape == "torus" and dims[1] >= dims[0]:
        raise ValueError(f"torus minor radius must be < major radius, got {tuple(dims)}")


def random_colour(rng: np.random.Generator, saturation: tuple[float, float] = (0.1, 0.9),
                  value: tuple[float, float] = (0.15, 0.95)) -> tuple[float, float, float]:
    """A random colour from HSV ranges, as linear RGB."""
    h = rng.random()
    s = rng.uniform(*saturation)
    v = rng.uniform(*value)
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return tuple(float(np.clip(c, 0.0, 1.0) ** 2.2) for c in rgb)  # sRGB-ish -> linear


def sample_distractor(rng: np.random.Generator) -> DistractorSpec:
    """A random table-top sized primitive (3 to 20 cm) with a plain random material."""
    shape = PRIMITIVES[int(rng.integers(len(PRIMITIVES)))]
    if shape == "box":
        dims = tuple(float(x) for x in rng.uniform(0.03, 0.18, size=3))
    elif shape in ("cylinder", "cone"):
        dims = (float(rng.uniform(0.02, 0.07)), float(rng.uniform(0.04, 0.2)))
    elif shape == "sphere":
        dims = (float(rng.uniform(0.02, 0.07)),)
    elif shape == "capsule":
        dims = (float(rng.uniform(0.015, 0.04)), float(rng.uniform(0.03, 0.14)))
    else:
        major = float(rng.uniform(0.03, 0.08))
        dims = (major, float(major * rng.uniform(0.15, 0.45)))
    material = Material(base_color=random_colour(rng), metallic=float(rng.choice([0.0, 0.0, 0.0, 0.8])),
                        roughness=float(rng.uniform(0.25, 0.9)))
    return DistractorSpec(shape, dims, material)


# ---------------------------------------------------------------------------------------------
# Meshes


def _lathe(points: np.ndarray, normals: np.ndarray, segments: int) -> tuple[np.ndarray, ...]:
    """Revolves a (P, 2) profile of (r, y) points with explicit (P, 2) profile normals about y.

    Consecutive equal points mark a crease (each copy keeps its own normal) and get no faces.
    Returns vertices (V, 3), faces (F, 3), normals (V, 3) and uv (V, 2) in metres.
    """
    P = len(points)
    theta = np.linspace(0.0, 2 * np.pi, segments + 1)
    c, s = np.cos(theta), np.sin(theta)
    r, y = points[:, 0], points[:, 1]
    verts = np.stack([r[:, None] * c, np.repeat(y[:, None], segments + 1, 1), -r[:, None] * s], -1)
    nr, ny = normals[:, 0], normals[:, 1]
    nrm = np.stack([nr[:, None] * c, np.repeat(ny[:, None], segments + 1, 1), -nr[:, None] * s], -1)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    u = theta[None, :] * max(float(r.max()), 1e-6)
    uv = np.stack([np.broadcast_to(u, (P, segments + 1)), np.repeat(arc[:, None], segments + 1, 1)], -1)
    idx = np.arange(P * (segments + 1)).reshape(P, segments + 1)
    faces = []
    for i in range(P - 1):
        if np.allclose(points[i], points[i + 1]):
            continue
        a, b, cc, d = idx[i, :-1], idx[i, 1:], idx[i + 1, :-1], idx[i + 1, 1:]
        if r[i] > 0:
            faces.append(np.stack([a, b, d], 1))
        if r[i + 1] > 0:
            faces.append(np.stack([a, d, cc], 1))
    return (verts.reshape(-1, 3), np.concatenate(faces).astype(np.int64), nrm.reshape(-1, 3),
            uv.reshape(-1, 2))


def _box(ex: float, ey: float, ez: float) -> tuple[np.ndarray, ...]:
    h = np.array([ex, ey, ez]) / 2
    verts, faces, normals, uv = [], [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            a1, a2 = [(axis + 1) % 3, (axis + 2) % 3]
            if sign < 0:
                a1, a2 = a2, a1
            # corners in (a1, a2) order such that (e_a1 x e_a2) = n: counter-clockwise from outside
            quad = []
            for s1, s2 in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign * h[axis]
                p[a1] = s1 * h[a1]
                p[a2] = s2 * h[a2]
                quad.append(p)
            base = len(verts)
            verts += quad
            normals += [n] * 4
            uv += [(p[a1] + h[a1], p[a2] + h[a2]) for p in quad]
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return (np.array(verts), np.array(faces, dtype=np.int64), np.array(normals),
            np.array(uv, dtype=np.float64))


def primitive_mesh(shape: str, dims: tuple[float, ...], segments: int = 32) -> tuple[np.ndarray, ...]:
    """The mesh of a primitive in its local frame (y up, tight box centred at the origin).

    Returns vertices (V, 3), faces (F, 3) int64, normals (V, 3) and uv (V, 2) in metres.
    """
    check_dims(shape, tuple(dims))
    if segments < 8:
        raise ValueError(f"segments must be >= 8, got {segments}")
    if shape == "box":
        return _box(*dims)
    if shape == "cylinder":
        r, h = dims
        pts = np.array([[0, -h / 2], [r, -h / 2], [r, -h / 2], [r, h / 2], [r, h / 2], [0, h / 2]])
        nrm = np.array([[0, -1], [0, -1], [1, 0], [1, 0], [0, 1], [0, 1]], dtype=np.float64)
        return _lathe(pts, nrm, segments)
    if shape == "cone":
        r, h = dims
        side = np.array([h, r]) / np.hypot(h, r)
        pts = np.array([[0, -h / 2], [r, -h / 2], [r, -h / 2], [0, h / 2]])
        nrm = np.array([[0, -1], [0, -1], side, side])
        return _lathe(pts, nrm, segments)
    if shape == "sphere":
        (r,) = dims
        a = np.linspace(-np.pi / 2, np.pi / 2, segments // 2 + 1)
        nrm = np.stack([np.cos(a), np.sin(a)], 1)
        nrm[0], nrm[-1] = (0, -1), (0, 1)
        pts = r * nrm
        pts[0, 0] = pts[-1, 0] = 0.0
        return _lathe(pts, nrm, segments)
    if shape == "capsule":
        r, length = dims
        a = np.linspace(-np.pi / 2, np.pi / 2, segments // 2 + 2)
        lower, upper = a[a <= 0], a[a >= 0]
        n_lo = np.stack([np.cos(lower), np.sin(lower)], 1)
        n_up = np.stack([np.cos(upper), np.sin(upper)], 1)
        pts = np.concatenate([r * n_lo + [0, -length / 2], r * n_up + [0, length / 2]])
        nrm = np.concatenate([n_lo, n_up])
        pts[0, 0] = pts[-1, 0] = 0.0
        return _lathe(pts, nrm, segments)
    R, r = dims  # torus about y
    a = np.linspace(0, 2 * np.pi, segments + 1)
    nrm = np.stack([np.cos(a), np.sin(a)], 1)
    pts = nrm * r + [R, 0]
    verts, faces, normals, uv = _lathe(pts, nrm, segments)
    return verts, faces, normals, uv
