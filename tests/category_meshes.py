"""A user's mesh folder for the tests: ``crate``, boxes of square footprint (4-fold about the up axis),
written as OBJ, PLY and GLB with the up axis on +z, as scans often come."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import yaml

# (footprint side, height) in arbitrary units: the folder's size range sets the metric size
CRATES = ((1.0, 0.6), (1.0, 1.1), (1.0, 0.45), (1.0, 0.8), (1.0, 1.4))


def crate_mesh(side: float, height: float, lid: bool) -> trimesh.Trimesh:
    """A box of square footprint ``side`` and ``height`` along +z, with a flat lid on top when ``lid``."""
    body = trimesh.creation.box(extents=(side, side, height))
    if not lid:
        return body
    top = trimesh.creation.box(extents=(0.6 * side, 0.6 * side, 0.08 * height))
    top.apply_translation((0, 0, 0.54 * height))
    return trimesh.util.concatenate([body, top])


def write_crate_folder(folder: Path, n: int = len(CRATES), **yaml_keys) -> Path:
    """``n`` crate meshes (.obj, .ply, .glb in turn) and a category.yaml in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, (side, height) in enumerate(CRATES[:n]):
        mesh = crate_mesh(side, height, lid=k % 2 == 1)
        ext = (".obj", ".ply", ".glb")[k % 3]
        if ext == ".glb":
            mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile([180, 120, 60, 255],
                                                                                (len(mesh.faces), 1)))
        data = mesh.export(file_type=ext[1:])
        (folder / f"crate{k}{ext}").write_bytes(data.encode() if isinstance(data, str) else data)
    spec = {"name": "crate", "symmetry": "4-fold", "size": [0.18, 0.3], "up": "+z", "front": "-y",
            "val": [f"crate{k}{(('.obj', '.ply', '.glb')[k % 3])}" for k in range(n - 2, n)] if n >= 4 else [],
            **yaml_keys}
    (folder / "category.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    return folder
