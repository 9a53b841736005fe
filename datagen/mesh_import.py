"""A mesh file as users have it, made fit to render and to label: read, cleaned and (when huge) decimated.

Formats: OBJ (with its .mtl: several materials, textures), GLB / glTF (the scene graph's node
transforms applied, embedded textures), PLY (vertex colours), STL. Each geometry of the file (an
OBJ's material groups, a glTF's meshes) is one part; the result is in the file's own units and axes.

What each later stage needs of a mesh, and what it gets:

- **Rendering** (colour, depth, instance mask, NOCS map) needs triangles, not a closed surface. A part
  whose cleaned surface is open (or has edges that no orientation makes consistent) is marked
  double-sided and the renderer draws it from both sides (datagen/render.py); a closed part is
  oriented outward. What is rendered is the file's triangles, cleaned and, above ``max_faces``,
  decimated: no hole is filled and nothing seen is remeshed. Inner faces are rendered as they are
  (the depth test hides them where the outer surface covers them).
- **Labels** (NOCS map, model points, box) come from that same cleaned and decimated mesh.
- **Surface points** (SPD's 1024 model points, the priors) are area-weighted samples on every
  triangle, inner faces included, as SPD samples ShapeNet's meshes for CAMERA's model points.
- **The tight box** (the NOCS normalisation) is the box of every vertex; inner faces lie inside the
  outer surface, so it is the outer surface's box.
- **A volume** (resting poses, ``can_lie``, footprints, the centre of mass) is the closed proxy that
  placement takes of every model: the convex hull of its vertices (datagen/scene.py ModelGeometry).

Cleaning, per part, with pymeshlab: close vertices merged (within 1e-6 of the diagonal; texture
coordinates are kept per face corner, so seams survive), duplicated faces (the same three vertices in
any order, e.g. a back face glued to a front one), degenerate (zero-area) faces and unreferenced
vertices removed, non-manifold edges repaired by removing the fewest faces, faces oriented
coherently. Decimation: quadric edge collapse (the texture-aware variant on textured parts, borders
kept) to ``max_faces`` over all parts, each part in proportion to its faces.

A file that cannot serve is one UserError naming it and the reason: it does not read, holds no
triangles (before or after cleaning), or has non-finite vertices. Imports are kept in memory by the
file's path, size and modification time, so a check and the generation after it read a file once.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from common.errors import UserError
from datagen.categories import MAX_FACES

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl")
MERGE_TOLERANCE = 1e-6  # of the file's box diagonal: vertices closer than this are one


@dataclass(frozen=True, eq=False)
class FileMaterial:
    """A part's own look as the file gives it; None fields: the file says nothing."""

    color: tuple[float, float, float] | None  # base colour in [0, 1]
    metallic: float | None
    roughness: float | None
    texture: np.ndarray | None  # (H, W, 3) uint8


@dataclass(frozen=True, eq=False)
class MeshPart:
    """One cleaned part, in the file's units and axes."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray | None  # (V, 2) float64 where the part is textured
    colors: np.ndarray | None  # (V, 4) uint8 where the file gives vertex colours
    material: FileMaterial | None  # None: the file gives the part no look
    double_sided: bool  # open (or not orientable): rendered from both sides


@dataclass(frozen=True, eq=False)
class ImportedMesh:
    parts: tuple[MeshPart, ...]
    faces_read: int  # triangles in the file
    faces_clean: int  # after cleaning
    decimated: bool  # whether the cleaned mesh was above max_faces


def import_mesh(path: str | Path, max_faces: int = MAX_FACES) -> ImportedMesh:
    """The file's parts read, cleaned and decimated to ``max_faces`` (see the module doc)."""
    path = Path(path)
    if max_faces < 100:
        raise ValueError(f"max_faces must be >= 100, got {max_faces}")
    try:
        st = os.stat(path)
    except OSError as e:
        raise UserError(f"mesh {path} does not load ({e.strerror})") from None
    return _import_cached(str(path.resolve()), st.st_size, st.st_mtime_ns, int(max_faces))


@functools.lru_cache(maxsize=64)
def _import_cached(path: str, size: int, mtime_ns: int, max_faces: int) -> ImportedMesh:
    del size, mtime_ns  # the cache key only: a changed file is read again
    geoms = _read(Path(path))
    raw = []
    for g in geoms:
        v = np.asarray(g.vertices, np.float64)
        if not np.all(np.isfinite(v)):
            raise UserError(f"mesh {path} has non-finite vertices")
        raw.append((g, v, np.asarray(g.faces, np.int64)))
    allv = np.concatenate([v for _, v, _ in raw])
    tol = MERGE_TOLERANCE * max(float(np.linalg.norm(np.ptp(allv, axis=0))), 1e-12)
    cleaned = [_clean(v, f, *_attributes(g), tol) for g, v, f in raw]
    cleaned = [c for c in cleaned if c is not None]
    if not cleaned:
        raise UserError(f"mesh {path} holds no triangles with an area (every face is degenerate)")
    n_clean = sum(len(c[0].face_matrix()) for c in cleaned)
    decimate = n_clean > max_faces
    parts = []
    for ms_mesh, ms, look in cleaned:
        if decimate:
            target = max(int(np.ceil(len(ms_mesh.face_matrix()) * max_faces / n_clean)) - 1, 4)
            ms_mesh = _decimate(ms, ms_mesh, target)
        parts.append(_part(ms_mesh, look))
    return ImportedMesh(tuple(parts), sum(len(f) for _, _, f in raw), n_clean, decimate)


def _read(path: Path) -> list[trimesh.Trimesh]:
    """The file's triangle geometries with the scene graph's transforms applied."""
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise UserError(f"mesh {path}: unknown format '{path.suffix}' (expected one of {', '.join(MESH_SUFFIXES)})")
    try:
        scene = trimesh.load(path, force="scene", process=False)
        geoms = scene.dump()
    except Exception as e:  # trimesh raises many types for a file it cannot read
        raise UserError(f"mesh {path} does not load ({type(e).__name__}: {e})") from None
    geoms = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not geoms:
        raise UserError(f"mesh {path} holds no triangles")
    return geoms


def _attributes(g: trimesh.Trimesh) -> tuple[np.ndarray | None, np.ndarray | None, FileMaterial | None]:
    """(uv (V, 2) | None, vertex colours (V, 4) uint8 | None, the part's material) of a geometry."""
    vis = g.visual
    if isinstance(vis, trimesh.visual.TextureVisuals):
        mat = vis.material
        colors = vis.vertex_attributes.get("color") if hasattr(vis, "vertex_attributes") else None
        colors = None if colors is None or len(colors) != len(g.vertices) else _rgba(colors)
        if mat is None:
            return None, colors, None
        img = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
        factor = getattr(mat, "baseColorFactor", None)
        if factor is None:
            factor = getattr(mat, "main_color", None)
        color = None if factor is None else tuple(float(c) for c in _rgba(np.asarray(factor)[None])[0, :3] / 255.0)
        uv = None if vis.uv is None or len(vis.uv) != len(g.vertices) else np.asarray(vis.uv, np.float64)
        tex = None
        if img is not None and uv is not None:
            tex = np.asarray(img.convert("RGB"))
            color = (1.0, 1.0, 1.0) if getattr(mat, "baseColorFactor", None) is None else color
        else:
            uv = None
        metallic = getattr(mat, "metallicFactor", None)
        rough = getattr(mat, "roughnessFactor", None)
        look = FileMaterial(color, None if metallic is None else float(metallic),
                            None if rough is None else float(rough), tex)
        return uv, colors, look
    if isinstance(vis, trimesh.visual.ColorVisuals) and vis.kind in ("face", "vertex"):
        c = _rgba(vis.face_colors if vis.kind == "face" else vis.vertex_colors)
        if np.all(c == c[0]):  # one colour for the part: its base colour
            return None, None, FileMaterial(tuple(float(x) / 255.0 for x in c[0, :3]), None, None, None)
        return None, _rgba(vis.vertex_colors), None
    return None, None, None


def _rgba(c) -> np.ndarray:
    """Colours as (N, 4) uint8 (floats in [0, 1] scaled)."""
    c = np.asarray(c)
    if c.dtype.kind == "f" and c.size and c.max() <= 1.0:
        c = c * 255.0
    c = np.clip(np.round(c), 0, 255).astype(np.uint8)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((len(c), 1), 255, np.uint8)], axis=1)
    return c


def _clean(v: np.ndarray, f: np.ndarray, uv, colors, look, tol: float):
    """(pymeshlab mesh, its MeshSet, look) of a part after cleaning (see the module doc); None when nothing is left."""
    import pymeshlab

    f = f[(f >= 0).all(1) & (f < len(v)).all(1)]
    if not len(f):
        return None
    kwargs = {}
    if uv is not None:
        kwargs["w_tex_coords_matrix"] = uv[f].reshape(-1, 2)
    if colors is not None:
        kwargs["v_color_matrix"] = colors.astype(np.float64) / 255.0
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32), **kwargs))
    ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(tol))
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    if not ms.current_mesh().face_number():
        return None
    ms.meshing_repair_non_manifold_edges(method="Remove Faces")
    ms.meshing_remove_unreferenced_vertices()
    if not ms.current_mesh().face_number():
        return None
    before = ms.current_mesh().face_matrix().copy()
    ms.meshing_re_orient_faces_coherently()
    if uv is not None:  # pymeshlab turns faces without their corners' texture coordinates: carry them along
        ms = _carry_wedges(ms, before, colors is not None)
    return ms.current_mesh(), ms, (uv is not None, colors is not None, look)


def _carry_wedges(ms, before: np.ndarray, coloured: bool):
    """A MeshSet whose mesh has the turned faces of ``ms``'s with each corner's texture coordinate moved with it
    (``before``: the faces before the turn, row for row)."""
    import pymeshlab

    m = ms.current_mesh()
    after = m.face_matrix()
    if after.shape != before.shape or np.array_equal(after, before) or not np.array_equal(
            np.sort(after, axis=1), np.sort(before, axis=1)):
        return ms
    perm = np.argmax(after[:, :, None] == before[:, None, :], axis=2)  # (F, 3): corner j was corner perm[j]
    wedge = np.take_along_axis(m.wedge_tex_coord_matrix().reshape(-1, 3, 2), perm[:, :, None], axis=1)
    kwargs = {"v_color_matrix": m.vertex_color_matrix()} if coloured else {}
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(vertex_matrix=m.vertex_matrix(), face_matrix=after,
                                w_tex_coords_matrix=wedge.reshape(-1, 2), **kwargs))
    return out


def _decimate(ms, mesh, target: int):
    if mesh.face_number() <= target:
        return mesh
    if mesh.has_wedge_tex_coord():
        ms.meshing_decimation_quadric_edge_collapse_with_texture(targetfacenum=target, preserveboundary=True,
                                                                 preservenormal=True, planarquadric=True)
    else:
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=target, preserveboundary=True, preservenormal=True,
                                                    preservetopology=True, planarquadric=True, autoclean=True)
    ms.meshing_remove_unreferenced_vertices()
    return ms.current_mesh()


def _part(mesh, look) -> MeshPart:
    """The pymeshlab mesh as a MeshPart: vertices split where a vertex has several texture coordinates."""
    textured, coloured, material = look
    v = np.asarray(mesh.vertex_matrix(), np.float64)
    f = np.asarray(mesh.face_matrix(), np.int64)
    colors = _rgba(mesh.vertex_color_matrix()) if coloured else None
    topology = trimesh.Trimesh(v, f, process=False)
    closed = bool(topology.is_watertight and topology.is_winding_consistent)
    wedge = np.asarray(mesh.wedge_tex_coord_matrix(), np.float64).reshape(len(f), 3, 2) if textured else None
    if closed:  # each body outward (a closed part may hold several, one inside another)
        body = trimesh.graph.connected_component_labels(topology.face_adjacency, node_count=len(f))
        tri = v[f]
        signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))  # 6 x the signed volume
        inward = np.bincount(body, weights=signed) < 0
        flip = inward[body]
        f[flip] = f[flip][:, [0, 2, 1]]
        if wedge is not None:
            wedge[flip] = wedge[flip][:, [0, 2, 1]]
    uv = None
    if wedge is not None:
        corner = np.concatenate([f.reshape(-1, 1).astype(np.float64), wedge.reshape(-1, 2)], axis=1)
        keys, inverse = np.unique(corner, axis=0, return_inverse=True)
        vid = keys[:, 0].astype(np.int64)
        v, uv = v[vid], keys[:, 1:]
        colors = None if colors is None else colors[vid]
        f = inverse.reshape(-1, 3).astype(np.int64)
    return MeshPart(v, f, uv, colors, material, not closed)
