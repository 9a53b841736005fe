"""Meshes as users have them, made here: one mesh folder per quirk (open, multi-part, duplicated or flipped
faces, textured multi-material OBJ, GLB with a node transform, vertex-coloured PLY, huge), each with its
category.yaml; and a fake ShapeNetCore tree in both layouts and ShapeNet's axes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
import yaml
from PIL import Image

QUIRKS = ("open_cup", "nested_bodies", "duplicated_faces", "flipped_normals", "textured_obj", "glb_transform",
          "coloured_ply", "huge")
HUGE_FACES = 327_680  # an icosphere of 7 subdivisions
HUGE_MAX_FACES = 20_000


def _write(mesh: trimesh.Trimesh | trimesh.Scene, path: Path) -> None:
    data = mesh.export(file_type=path.suffix[1:])
    path.write_bytes(data.encode() if isinstance(data, str) else data)


def open_cup(height: float = 1.0, radius: float = 0.4, sections: int = 48) -> trimesh.Trimesh:
    """A cylinder along +z without its top cap: a cup with walls of no thickness, open at the top."""
    cyl = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    top = np.isclose(cyl.vertices[cyl.faces][:, :, 2], height / 2).all(1)
    return trimesh.Trimesh(cyl.vertices, cyl.faces[~top], process=False)


def _textured_obj(folder: Path, name: str) -> None:
    """Two material groups written by hand as an exporter does: a textured box body, a plain lid."""
    body = trimesh.creation.box(extents=(1.0, 0.8, 0.6))
    lid = trimesh.creation.box(extents=(0.5, 0.1, 0.4))
    lid.apply_translation((0, 0.45, 0))
    checker = (np.indices((64, 64)).sum(0) // 8 % 2 * 200 + 30).astype(np.uint8)
    Image.fromarray(np.stack([checker, checker // 2, 255 - checker], -1)).save(folder / f"{name}_checker.png")
    (folder / f"{name}.mtl").write_text(f"newmtl body\nKd 1 1 1\nmap_Kd {name}_checker.png\n\n"
                                        "newmtl lid\nKd 0.1 0.6 0.2\n")
    lines = [f"mtllib {name}.mtl"]
    for v in (*body.vertices, *lid.vertices):
        lines.append("v {:.6f} {:.6f} {:.6f}".format(*v))
    uv = (body.vertices[:, [0, 2]] - body.vertices[:, [0, 2]].min(0)) / np.ptp(body.vertices[:, [0, 2]], axis=0)
    lines += ["vt {:.6f} {:.6f}".format(*t) for t in uv]
    lines.append("usemtl body")
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in f) for f in body.faces]
    lines.append("usemtl lid")
    lines += ["f " + " ".join(str(i + 1 + len(body.vertices)) for i in f) for f in lid.faces]
    (folder / f"{name}.obj").write_text("\n".join(lines) + "\n")


def write_quirk_folder(quirk: str, folder: Path) -> Path:
    """A mesh folder of one mesh with ``quirk`` and its category.yaml (see QUIRKS)."""
    folder.mkdir(parents=True, exist_ok=True)
    spec = {"name": quirk.replace("_", "-"), "symmetry": "none", "size": [0.16, 0.24]}
    if quirk == "open_cup":
        _write(open_cup(), folder / "cup.obj")
        spec.update(up="+z", front="-y")
    elif quirk == "nested_bodies":  # a box holding a sphere, one file
        inner = trimesh.creation.icosphere(subdivisions=2, radius=0.25)
        _write(trimesh.util.concatenate([trimesh.creation.box(extents=(1.0, 0.7, 0.8)), inner]),
               folder / "nested.ply")
    elif quirk == "duplicated_faces":  # every face twice as it is and once turned, in an STL (no shared vertices)
        c = trimesh.creation.capsule(height=0.6, radius=0.3)
        f = np.concatenate([c.faces, c.faces, c.faces[:, ::-1]])
        _write(trimesh.Trimesh(c.vertices, f, process=False), folder / "doubled.stl")
    elif quirk == "flipped_normals":  # a closed cone, every other face turned inside out
        cone = trimesh.creation.cone(radius=0.4, height=0.9, sections=32)
        f = cone.faces.copy()
        f[::2] = f[::2, ::-1]
        _write(trimesh.Trimesh(cone.vertices, f, process=False), folder / "flipped.obj")
        spec.update(up="+z", front="-y")
    elif quirk == "textured_obj":
        _textured_obj(folder, "chest")
    elif quirk == "glb_transform":  # the geometry is (1, 0.5, 0.25); its node turns it 90 degrees about x, scales 3
        scene = trimesh.Scene()
        T = trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)) @ np.diag([3.0, 3.0, 3.0, 1.0])
        T[:3, 3] = (5.0, -2.0, 1.0)
        box = trimesh.creation.box(extents=(1.0, 0.5, 0.25))
        box.visual = trimesh.visual.ColorVisuals(box, face_colors=np.tile([40, 90, 200, 255], (12, 1)))
        scene.add_geometry(box, geom_name="slab", node_name="slab", transform=T)
        _write(scene, folder / "slab.glb")
    elif quirk == "coloured_ply":  # red above the equator, blue below
        s = trimesh.creation.icosphere(subdivisions=3)
        s.vertices *= (0.5, 0.35, 0.4)
        col = np.where(s.vertices[:, 1:2] > 0, [230, 20, 20, 255], [20, 20, 230, 255]).astype(np.uint8)
        _write(trimesh.Trimesh(s.vertices, s.faces, vertex_colors=col, process=False), folder / "painted.ply")
    elif quirk == "huge":
        s = trimesh.creation.icosphere(subdivisions=7)
        s.vertices *= (0.5, 0.3, 0.4)
        assert len(s.faces) == HUGE_FACES
        _write(s, folder / "dense.ply")
        spec["max_faces"] = HUGE_MAX_FACES
    else:
        raise ValueError(f"unknown quirk {quirk}")
    (folder / "category.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    return folder


# ShapeNet's axes: v1 as NOCS (y up, a mug's handle on +x); v2 = v1 turned 90 degrees about y (x2 = z1, z2 = -x1)
V1_TO_V2 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def mug_mesh(radius: float, height: float, handle: float) -> trimesh.Trimesh:
    """A mug in NOCS axes: an open cylinder body about y (axis at x = 0), a box handle on +x of length ``handle``."""
    body = open_cup(height, radius)
    body.vertices = body.vertices[:, [0, 2, 1]] * (1, 1, -1)  # +z up -> +y up (faces keep their sense)
    grip = trimesh.creation.box(extents=(handle, 0.5 * height, 0.08 * radius))
    grip.apply_translation((radius + handle / 2 - 0.02 * radius, 0, 0))
    return trimesh.util.concatenate([body, grip])


def laptop_mesh(width: float) -> trimesh.Trimesh:
    """A laptop in NOCS axes: a flat base and a screen standing at its back (-z), its width along x."""
    base = trimesh.creation.box(extents=(width, 0.04, 0.7 * width))
    screen = trimesh.creation.box(extents=(width, 0.6 * width, 0.03))
    screen.apply_translation((0, 0.3 * width, -0.35 * width))
    return trimesh.util.concatenate([base, screen])


def write_fake_shapenet(root: Path) -> dict[str, dict[str, str]]:
    """A ShapeNetCore tree of mugs (03797390) and laptops (03642806), half of each in v1's layout and axes
    (``ID/model.obj``), half in v2's (``ID/models/model_normalized.obj``); a folder without a model too.
    Returns {synset: {model id: 'v1' | 'v2'}}."""
    out: dict[str, dict[str, str]] = {}
    for synset, meshes in (("03797390", [mug_mesh(0.4 + 0.04 * k, 0.9 + 0.1 * k, 0.3) for k in range(4)]),
                           ("03642806", [laptop_mesh(1.0 + 0.1 * k) for k in range(4)])):
        out[synset] = {}
        for k, mesh in enumerate(meshes):
            mid = f"{synset[-4:]}{k:04d}aa"
            v2 = k % 2 == 1
            d = root / synset / mid
            m = mesh.copy()
            if v2:
                m.vertices = m.vertices @ V1_TO_V2.T
                (d / "models").mkdir(parents=True)
                _write(m, d / "models" / "model_normalized.obj")
            else:
                d.mkdir(parents=True)
                _write(m, d / "model.obj")
            out[synset][mid] = "v2" if v2 else "v1"
        (root / synset / "not_a_model").mkdir()
    return out
