"""A category from a folder of the user's meshes: its ``category.yaml``, its splits, and each mesh
brought into the NOCS frame.

Folder layout::

    <folder>/category.yaml     name, symmetry, size; optional up, front, val, test, val_fraction,
                               split_seed, materials, can_lie, synset, max_faces
    <folder>/*.obj|*.glb|*.gltf|*.ply|*.stl   one instance each (an OBJ's .mtl and textures beside it)

``up`` and ``front`` name the mesh axes (``+x``, ``-z``, ...) that become NOCS +y (up) and +z
(front); the default is the NOCS frame itself. ``val`` / ``test`` list file names of those splits
and the rest is train; without lists a draw seeded by ``split_seed`` puts ``val_fraction`` of the
files into val. Each instance is the mesh read, cleaned and decimated to ``max_faces``
(datagen/mesh_import.py, which says what each stage takes of a mesh: open, multi-part and huge meshes
serve), turned into NOCS axes, its tight box centred at the origin and its diagonal scaled to 1 (as
the procedural categories); its metric diagonal is drawn uniformly in ``size`` from the instance's
random stream. A part's own colour, texture or vertex colours are kept; one without gets a material
drawn from ``materials`` (datagen.materials.MATERIAL_KINDS).

A mug (a category named ``mug``, e.g. from ShapeNetCore) needs its body's axis for SPD's mug frame and
its handle's faces for the handle's visibility: ``split_mug_handle`` finds both in the mesh.

A mesh that cannot serve is one UserError naming the file: it does not read, holds no triangles, has
non-finite vertices, or has no extent along an axis (the normalisation needs a box).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml

from common.errors import UserError
from datagen.mesh_import import MAX_FACES, MESH_SUFFIXES, MeshPart, import_mesh
from datagen.shapes.base import Material, Part, Shape

_KEYS = ("name", "symmetry", "size", "up", "front", "val", "test", "val_fraction", "split_seed", "materials",
         "can_lie", "synset", "max_faces")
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
    mf = spec.get("max_faces", MAX_FACES)
    if isinstance(mf, bool) or not isinstance(mf, int) or mf < 100:
        raise UserError(f"{path}: key 'max_faces' must be an integer >= 100, got {mf!r}")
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
    return split_named({p.name: p for p in files}, str(Path(folder) / "category.yaml"), "a mesh of the folder", val,
                       test, (), val_fraction, split_seed)


def split_named(named: dict[str, Path], where: str, what: str, val: tuple[str, ...], test: tuple[str, ...],
                train: tuple[str, ...], val_fraction: float, split_seed: int) -> dict[str, list[Path]]:
    """{split: files} of named files: the listed names in their splits in the lists' order (train: the rest,
    sorted, unless listed), else a seeded draw of ``val_fraction`` into val. ``where`` / ``what`` name the lists'
    place and what a name should be, for the one-line errors."""
    names = sorted(named)
    lists = (*train, *val, *test)
    twice = sorted({n for n in lists if lists.count(n) > 1})
    if twice:
        raise UserError(f"{where}: {twice[0]} is listed twice in train / val / test")
    for split, listed in (("train", train), ("val", val), ("test", test)):
        missing = [n for n in listed if n not in named]
        if missing:
            raise UserError(f"{where}: {split} lists {missing[0]}, which is not {what}")
    if train or val or test:
        held = set(val) | set(test)
        chosen = train or [n for n in names if n not in held]
        return {"train": [named[n] for n in chosen], "val": [named[n] for n in val], "test": [named[n] for n in test]}
    order = np.random.default_rng(split_seed).permutation(len(names))
    n_val = int(round(val_fraction * len(names)))
    if val_fraction > 0 and len(names) >= 2:
        n_val = min(max(n_val, 1), len(names) - 1)
    drawn = set(order[:n_val].tolist())
    return {"train": [named[n] for i, n in enumerate(names) if i not in drawn],
            "val": [named[n] for i, n in enumerate(names) if i in drawn], "test": []}


def _rotation(up: str, front: str) -> np.ndarray:
    """R with R @ up_axis = +y and R @ front_axis = +z (rows: the mesh axes that become x, y, z)."""
    u, f = np.array(_AXES[up], float), np.array(_AXES[front], float)
    return np.stack([np.cross(u, f), u, f])


def _material(part: MeshPart, rng: np.random.Generator, kinds: tuple[str, ...]) -> Material:
    """The part's own colour or texture, white under vertex colours, else a material drawn from ``kinds``."""
    from datagen.materials import MATERIAL_KINDS

    m = part.material
    if m is not None and (m.texture is not None or m.color is not None):
        return Material(m.color or (1.0, 1.0, 1.0), m.metallic or 0.0, 0.5 if m.roughness is None else m.roughness,
                        m.texture)
    if part.colors is not None:
        return Material((1.0, 1.0, 1.0), 0.0, 0.5)
    kind = kinds[int(rng.integers(len(kinds)))]
    return MATERIAL_KINDS[kind](rng)


def load_user_mesh(path: str | Path, name: str, up: str, front: str, size: tuple[float, float],
                   kinds: tuple[str, ...], rng: np.random.Generator, max_faces: int = MAX_FACES) -> Shape:
    """One mesh file as a Shape in metres (NOCS axes, diagonal drawn in ``size``); see the module doc."""
    path = Path(path)
    mesh = import_mesh(path, max_faces)
    R = _rotation(up, front)
    allv = np.concatenate([p.vertices for p in mesh.parts]) @ R.T
    ext = np.ptp(allv, axis=0)
    diag = float(np.linalg.norm(ext))
    if not diag > 0 or ext.min() < 1e-3 * diag:
        raise UserError(f"mesh {path} is degenerate: its box is {np.round(ext, 6).tolist()}; the NOCS "
                        f"normalisation needs an extent along every axis")
    centre = (allv.min(0) + allv.max(0)) / 2
    metric = float(rng.uniform(*size))
    parts = []
    for k, p in enumerate(mesh.parts):
        v = (p.vertices @ R.T - centre) * (metric / diag)
        parts.append(Part(f"part{k}", v, p.faces, _material(p, rng, kinds), p.uv, not p.double_sided, p.colors,
                          p.double_sided))
    params = {"source": path.name, "diagonal_m": metric, "faces_read": mesh.faces_read,
              "faces_clean": mesh.faces_clean, "decimated": mesh.decimated,
              "faces": int(sum(len(p.faces) for p in parts))}
    axis = None
    if name == "mug":  # SPD's mug frame needs the body's axis; the renderer the handle's faces
        parts, axis = split_mug_handle(parts)
    return Shape(name, path.stem, parts, params, axis)


def split_mug_handle(parts: list[Part]) -> tuple[list[Part], float]:
    """A mug's parts with the handle's faces moved into parts named ``handle`` (NOCS axes: y up, handle on +x),
    and the x of the body's axis.

    The axis is where SPD's preprocessing puts it for ShapeNet's mugs: the body is round, its far side
    from the handle at the lowest x, so the axis lies half the body's depth (z extent) inside it. A face
    is the handle's where its centre lies outside the body, farther from the axis than the body's radius
    at that height (the largest |z| of surface points in its fiftieth of the height or the next) by more than 4 %.
    """
    allv = np.concatenate([p.vertices for p in parts])
    lo, hi = allv.min(0), allv.max(0)
    axis = float(lo[0] + (hi[2] - lo[2]) / 2)
    # the body's radius by height, from points on the surface (a CAD mesh's long faces have no vertex between)
    from datagen.library import sample_surface

    surf = sample_surface(parts, 20_000, np.random.default_rng(0))
    edges = np.linspace(lo[1], hi[1], 51)
    slab = np.clip(np.searchsorted(edges, surf[:, 1]) - 1, 0, 49)
    radius = np.zeros(50)
    np.maximum.at(radius, slab, np.abs(surf[:, 2]))
    radius = np.maximum(radius, np.maximum(np.roll(radius, 1), np.roll(radius, -1)))  # neighbouring slabs
    out = []
    for p in parts:
        c = p.vertices[p.faces].mean(1)  # (F, 3)
        r = np.hypot(c[:, 0] - axis, c[:, 2])
        at = radius[np.clip(np.searchsorted(edges, c[:, 1]) - 1, 0, 49)]
        handle = (c[:, 0] > axis) & (r > 1.04 * at)
        for name, keep in (("handle" if p.name == "part0" else f"handle_{p.name}", handle), (p.name, ~handle)):
            if keep.any():
                out.append(_sub_part(p, keep, name))
    return out, axis


def _sub_part(p: Part, keep: np.ndarray, name: str) -> Part:
    """The part's faces where ``keep`` (F,) with the vertices they use."""
    faces = p.faces[keep]
    used = np.unique(faces)
    remap = np.full(len(p.vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    sub = None if p.uv is None else p.uv[used]
    col = None if p.colors is None else p.colors[used]
    return dataclasses.replace(p, name=name, vertices=p.vertices[used], faces=remap[faces], uv=sub, colors=col)
