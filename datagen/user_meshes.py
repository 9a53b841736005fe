"""A category from a folder of the user's meshes: its ``category.yaml``, its splits, and each mesh
brought into the NOCS frame.

Folder layout::

    <folder>/category.yaml     name, symmetry, size; optional up, front, val, test, val_fraction,
                               split_seed, materials, can_lie, synset
    <folder>/*.obj|*.ply|*.glb one instance each (an OBJ's .mtl and textures beside it)

``up`` and ``front`` name the mesh axes (``+x``, ``-z``, ...) that become NOCS +y (up) and +z
(front); the default is the NOCS frame itself. ``val`` / ``test`` list file names of those splits
and the rest is train; without lists a draw seeded by ``split_seed`` puts ``val_fraction`` of the
files into val. Each instance is the mesh turned into NOCS axes, its tight box centred at the origin
and its diagonal scaled to 1 (as the procedural categories); its metric diagonal is drawn
uniformly in ``size`` from the instance's random stream. A mesh's own colour or texture is kept;
one without gets a material drawn from ``materials`` (datagen.materials.MATERIAL_KINDS).

A mesh must load, hold triangles, be watertight (its NOCS map and surface points need a closed
surface) and span all three axes (the normalisation needs a box); anything else is one UserError
naming the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import yaml

from common.errors import UserError
from datagen.shapes.base import Material, Part, Shape

MESH_SUFFIXES = (".obj", ".ply", ".glb")
_KEYS = ("name", "symmetry", "size", "up", "front", "val", "test", "val_fraction", "split_seed", "materials",
         "can_lie", "synset")
_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def read_category_yaml(folder: Path) -> dict:
    """The checked keys of ``<folder>/category.yaml`` (name defaults to the folder's name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"category mesh folder not found: {folder}")
    path = folder / "category.yaml"
    if not path.is_file():
        raise UserError(f"{path}: missing (a mesh folder's category.yaml gives name, symmetry and size)")
    try:
        spec = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise UserError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(spec, dict):
        raise UserError(f"{path}: the top level must be a mapping")
    unknown = sorted(set(spec) - set(_KEYS))
    if unknown:
        raise UserError(f"{path}: unknown key '{unknown[0]}' (known: {', '.join(_KEYS)})")
    spec.setdefault("name", folder.name)
    for k in ("up", "front"):
        if k in spec and spec[k] not in _AXES:
            raise UserError(f"{path}: key '{k}' must be one of {list(_AXES)}, got {spec[k]!r}")
    if np.dot(_AXES[spec.get("up", "+y")], _AXES[spec.get("front", "+z")]) != 0:
        raise UserError(f"{path}: up {spec.get('up', '+y')} and front {spec.get('front', '+z')} must be "
                        f"perpendicular axes")
    for k in ("val", "test", "materials"):
        if k in spec:
            if not isinstance(spec[k], list) or not all(isinstance(x, str) for x in spec[k]):
                raise UserError(f"{path}: key '{k}' must be a list of strings, got {spec[k]!r}")
            spec[k] = tuple(spec[k])
    if "size" in spec and (not isinstance(spec["size"], list) or len(spec["size"]) != 2
                           or not all(isinstance(x, (int, float)) for x in spec["size"])):
        raise UserError(f"{path}: key 'size' must be [smallest, largest] metres, got {spec['size']!r}")
    vf = spec.get("val_fraction", 0.2)
    if isinstance(vf, bool) or not isinstance(vf, (int, float)) or not 0 <= vf < 1:
        raise UserError(f"{path}: key 'val_fraction' must be a number in [0, 1), got {vf!r}")
    if not isinstance(spec.get("split_seed", 0), int):
        raise UserError(f"{path}: key 'split_seed' must be an integer, got {spec['split_seed']!r}")
    if "can_lie" in spec and not isinstance(spec["can_lie"], bool):
        raise UserError(f"{path}: key 'can_lie' must be true or false, got {spec['can_lie']!r}")
    return spec


def mesh_files(folder: str | Path) -> list[Path]:
    """The folder's mesh files, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())


def split_files(folder: str | Path, val: tuple[str, ...] = (), test: tuple[str, ...] = (), val_fraction: float = 0.2,
                split_seed: int = 0) -> dict[str, list[Path]]:
    """{split: files} of a mesh folder (see the module doc)."""
    files = mesh_files(folder)
    if not files:
        raise UserError(f"category mesh folder {folder} holds no mesh ({', '.join(MESH_SUFFIXES)})")
    by_name = {p.name: p for p in files}
    twice = sorted({n for n in (*val, *test) if (*val, *test).count(n) > 1})
    if twice:
        raise UserError(f"{Path(folder) / 'category.yaml'}: {twice[0]} is listed twice in val / test")
    for split, names in (("val", val), ("test", test)):
        missing = [n for n in names if n not in by_name]
        if missing:
            raise UserError(f"{Path(folder) / 'category.yaml'}: {split} lists {missing[0]}, which is not a mesh "
                            f"of the folder")
    if val or test:
        held = set(val) | set(test)
        return {"train": [p for p in files if p.name not in held], "val": [by_name[n] for n in val],
                "test": [by_name[n] for n in test]}
    order = np.random.default_rng(split_seed).permutation(len(files))
    n_val = int(round(val_fraction * len(files)))
    if val_fraction > 0 and len(files) >= 2:
        n_val = min(max(n_val, 1), len(files) - 1)
    chosen = set(order[:n_val].tolist())
    return {"train": [p for i, p in enumerate(files) if i not in chosen],
            "val": [p for i, p in enumerate(files) if i in chosen], "test": []}


def _rotation(up: str, front: str) -> np.ndarray:
    """R with R @ up_axis = +y and R @ front_axis = +z (rows: the mesh axes that become x, y, z)."""
    u, f = np.array(_AXES[up], float), np.array(_AXES[front], float)
    return np.stack([np.cross(u, f), u, f])


def _material(geom: trimesh.Trimesh, rng: np.random.Generator, kinds: tuple[str, ...]
              ) -> tuple[Material, np.ndarray | None]:
    """The mesh's own colour or texture (with its UVs), else one drawn from ``kinds``."""
    from datagen.materials import MATERIAL_KINDS

    vis = geom.visual
    if isinstance(vis, trimesh.visual.TextureVisuals) and vis.material is not None:
        mat = vis.material
        img = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
        uv = None if vis.uv is None else np.asarray(vis.uv, np.float64)
        factor = getattr(mat, "baseColorFactor", None)
        if factor is None:
            factor = getattr(mat, "main_color", None)
        color = (0.8, 0.8, 0.8) if factor is None else tuple(float(c) / 255.0 for c in np.asarray(factor)[:3])
        if img is not None and uv is not None and len(uv) == len(geom.vertices):
            tex = np.asarray(img.convert("RGB"))
            return Material(color, float(getattr(mat, "metallicFactor", None) or 0.0),
                            float(getattr(mat, "roughnessFactor", None) or 0.5), tex), np.clip(uv, 0, 1)
        if factor is not None:
            return Material(color, 0.0, 0.5), None
    if isinstance(vis, trimesh.visual.ColorVisuals) and vis.kind in ("face", "vertex"):
        c = np.asarray(vis.vertex_colors if vis.kind == "vertex" else vis.face_colors)[:, :3].mean(0) / 255.0
        return Material(tuple(float(x) for x in c), 0.0, 0.5), None
    kind = kinds[int(rng.integers(len(kinds)))]
    return MATERIAL_KINDS[kind](rng), None


def load_user_mesh(path: str | Path, name: str, up: str, front: str, size: tuple[float, float],
                   kinds: tuple[str, ...], rng: np.random.Generator) -> Shape:
    """One mesh file as a Shape in metres (NOCS axes, diagonal drawn in ``size``); see the module doc."""
    path = Path(path)
    try:
        scene = trimesh.load(path, force="scene", process=False)
    except Exception as e:  # trimesh raises many types for a file it cannot read
        raise UserError(f"mesh {path} does not load ({type(e).__name__}: {e})") from None
    geoms = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not geoms:
        raise UserError(f"mesh {path} holds no triangles")
    R = _rotation(up, front)
    parts = []
    for k, g in enumerate(geoms):
        v = np.asarray(g.vertices, np.float64)
        if not np.all(np.isfinite(v)):
            raise UserError(f"mesh {path} has non-finite vertices")
        closed = trimesh.Trimesh(v, np.asarray(g.faces), process=True)
        if not closed.is_watertight:
            raise UserError(f"mesh {path} is not watertight (part {k}: open edges); the NOCS map and the surface "
                            f"points need a closed surface (repair it, e.g. with trimesh's fill_holes)")
        mat, uv = _material(g, rng, kinds)
        parts.append(Part(f"part{k}", v @ R.T, np.asarray(g.faces, np.int64), mat, uv, True))
    allv = np.concatenate([p.vertices for p in parts])
    ext = np.ptp(allv, axis=0)
    diag = float(np.linalg.norm(ext))
    if not diag > 0 or ext.min() < 1e-3 * diag:
        raise UserError(f"mesh {path} is degenerate: its box is {np.round(ext, 6).tolist()}; the NOCS "
                        f"normalisation needs an extent along every axis")
    centre = (allv.min(0) + allv.max(0)) / 2
    metric = float(rng.uniform(*size))
    for p in parts:
        p.vertices = (p.vertices - centre) * (metric / diag)
    return Shape(name, path.stem, parts, {"source": path.name, "diagonal_m": metric})
