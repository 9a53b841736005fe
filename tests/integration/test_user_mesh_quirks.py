"""Meshes as users have them, one quirk each (tests/mesh_quirks.py), end to end: the mesh folder's instance
written into a library, its prior built, frames rendered with the real OSMesa renderer, and the frames held
to the on-disk contract: the label's pose takes the NOCS map onto the back-projected depth.

Also what each quirk asks of its own: an open cup is seen from both sides (its mask is its whole
silhouette), two bodies keep the outer one's box, duplicated faces go, flipped faces are turned outward,
the OBJ's texture and the PLY's vertex colours reach the colour image, the GLB's node transform is
applied, and a 300k-face mesh is rendered decimated to its max_faces."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
import yaml

from datagen import nocs_io
from tests.mesh_quirks import HUGE_FACES, HUGE_MAX_FACES, QUIRKS, write_quirk_folder

TINY = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "tiny.yaml").read_text())


def _world(quirk: str, tmp_path):
    """(dataset config, library root, frames root, prior) of one quirk's mesh: 1 instance, 3 frames of it alone."""
    from datagen.dataset_config import dataset_config_from_dict
    from datagen.library_cli import make_meshes
    from datagen.priors import build_priors
    from datagen.shard_writer import render_shard

    folder = write_quirk_folder(quirk, tmp_path / "meshes_in")
    with open(folder / "category.yaml", "a") as fh:
        fh.write("val_fraction: 0\n")
    scene = dict(TINY["data"]["scene"], min_objects=1, max_objects=1, max_distractors=0)
    cfg = dataset_config_from_dict(dict(TINY["data"], meshes=str(tmp_path / "lib"), scene=scene,
                                        categories=[{"meshes": str(folder)}], splits={"train": {"frames": 3}}))
    make_meshes("all", "train", 1, tmp_path / "lib", categories=cfg.category_set, progress=False)
    prior = build_priors(1, 0, 5, cfg.category_set)
    render_shard(cfg, 0, 1, tmp_path / "frames")
    return cfg, tmp_path / "lib", tmp_path / "frames", prior


def _frames(root):
    K = json.loads((root / "intrinsics.json").read_text())
    K = np.array([[K["fx"], 0, K["cx"]], [0, K["fy"], K["cy"]], [0, 0, 1.0]])
    for prefix in (root / "train_list.txt").read_text().split():
        yield nocs_io.load_frame(str(root / prefix)), K


@pytest.mark.parametrize("quirk", QUIRKS)
def test_a_mesh_as_users_have_it_renders_to_the_contract(quirk, tmp_path):
    from datagen.library import MeshLibrary

    cfg, lib_root, root, prior = _world(quirk, tmp_path)
    assert prior.shape == (1, 1024, 3) and np.isfinite(prior).all() and np.abs(prior).max() <= 0.5 + 1e-6
    lib = MeshLibrary(lib_root)
    (meta,) = lib.instances("train", categories=cfg.category_set)
    assert meta.source == "mesh folder" and np.isclose(np.linalg.norm(meta.extent), 1.0)
    scene = lib.load_scene(meta)
    geoms = list(scene.geometry.values())
    residuals, covered = [], []
    for f, K in _frames(root):
        P = nocs_io.back_project(f.depth_mm, K)
        lab = f.label
        for k, iid in enumerate(lab["instance_ids"]):
            m = (f.mask == iid) & (f.depth_mm > 0)
            s, R, t = float(lab["scales"][k]), lab["rotations"][k].astype(np.float64), lab["translations"][k]
            residuals.append(np.linalg.norm(P[m] - (s * f.nocs[m].astype(np.float64) @ R.T + t), axis=1))
            if quirk == "open_cup":  # the whole silhouette: the projected hull of the cup's vertices, filled
                v = np.concatenate([g.vertices for g in geoms]) @ (s * R).T + t
                uv = v[:, :2] / v[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
                hull = np.zeros(f.mask.shape, np.uint8)
                cv2.fillConvexPoly(hull, np.round(cv2.convexHull(uv.astype(np.float32))[:, 0]).astype(np.int32), 1)
                covered.append((f.mask == iid).sum() / max(hull.sum(), 1))
            if quirk == "coloured_ply":  # red above, blue below: both reach the colour image
                rgb = f.color[f.mask == iid].astype(int)
                assert (rgb[:, 0] > 2 * rgb[:, 2] + 10).sum() > 20 and (rgb[:, 2] > 2 * rgb[:, 0] + 10).sum() > 20
    r = np.concatenate(residuals) * 1000.0
    assert len(r) > 1000 and np.median(r) < 1.0 and np.percentile(r, 99) < 2.5, (np.median(r), np.percentile(r, 99))
    ext = np.asarray(meta.extent) / np.asarray(meta.extent).max()
    sided = [bool(g.visual.material.doubleSided) for g in geoms]
    faces = sum(len(g.faces) for g in geoms)
    if quirk == "open_cup":
        assert sided == [True] and min(covered) > 0.9, covered  # culled back faces would leave the inside out
    elif quirk == "nested_bodies":
        assert not any(sided) and np.allclose(ext, np.array([1.0, 0.7, 0.8]), atol=1e-3)  # the outer box's
    elif quirk == "duplicated_faces":
        assert not any(sided) and faces == len(trimesh.creation.capsule(height=0.6, radius=0.3).faces)
    elif quirk == "flipped_normals":
        v = np.concatenate([g.vertices for g in geoms])
        f = np.concatenate([g.faces for g in geoms])
        assert not any(sided) and trimesh.Trimesh(v, f).volume > 0  # closed, turned outward
    elif quirk == "textured_obj":
        tex = [g for g in geoms if getattr(g.visual.material, "baseColorTexture", None) is not None]
        assert len(geoms) == 2 and len(tex) == 1
        assert meta.params["source"] == "chest.obj"
    elif quirk == "glb_transform":  # (1, 0.5, 0.25) turned 90 degrees about x: (1, 0.25, 0.5)
        assert np.allclose(ext, [1.0, 0.25, 0.5], atol=1e-3)
    elif quirk == "coloured_ply":
        assert all("color" in g.visual.vertex_attributes for g in geoms)
    elif quirk == "huge":
        assert meta.params["faces_read"] == HUGE_FACES and HUGE_MAX_FACES * 0.9 <= faces <= HUGE_MAX_FACES
