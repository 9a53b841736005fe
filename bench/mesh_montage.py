"""Renders four instances of each category into assets/meshes.png (for the README).

    .venv/bin/python bench/mesh_montage.py [--out assets/meshes.png] [--split train] [--seed 0]
    .venv/bin/python bench/mesh_montage.py --categories teapot --out assets/teapot.png
    .venv/bin/python bench/mesh_montage.py --categories path/to/mesh_folder --per-category 8 --out assets/x.png

A comma-separated item that is a folder is a mesh-folder category (its category.yaml).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from datagen.categories import NOCS_NAMES, CategoryEntry, resolve_categories
from datagen.library import generate_instance, shape_to_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="assets/meshes.png")
    ap.add_argument("--split", default="train")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-category", type=int, default=4)
    ap.add_argument("--size", type=int, default=160)
    ap.add_argument("--categories", default=",".join(NOCS_NAMES),
                    help="built-in categories or mesh folders, comma-separated")
    args = ap.parse_args()
    from datagen.gl_context import pyrender  # the one module that sets up the GL platform and imports pyrender

    renderer = pyrender.OffscreenRenderer(args.size, args.size)
    eye = np.array([1.2, 0.8, 1.0])
    fwd = -eye / np.linalg.norm(eye)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, np.cross(right, fwd), -fwd, eye
    rows = []
    cats = resolve_categories(tuple(CategoryEntry(meshes=c) if Path(c).is_dir() else c
                                    for c in args.categories.split(",")))
    for cat in cats.names:
        tiles = []
        for i in range(args.per_category):
            scene = pyrender.Scene(ambient_light=[0.3] * 3, bg_color=[1.0, 1.0, 1.0, 1.0])
            for geom in shape_to_scene(generate_instance(cat, args.split, i, args.seed, cats).shape).geometry.values():
                scene.add(pyrender.Mesh.from_trimesh(geom))  # an open part's doubleSided turns culling off
            scene.add(pyrender.PerspectiveCamera(yfov=0.6), pose=pose)
            scene.add(pyrender.DirectionalLight(intensity=4.0), pose=pose)
            color, _ = renderer.render(scene)
            tiles.append(color)
        rows.append(np.concatenate(tiles, axis=1))
    renderer.delete()
    cv2.imwrite(args.out, cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
