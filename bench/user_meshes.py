"""`datagen meshes` on a mesh-folder category of huge meshes: 30 OBJ files of 200k faces each.

    .venv/bin/python bench/user_meshes.py [--meshes 30] [--faces 200000] [--max-faces 200000] [--format obj]

Writes ``--meshes`` files (an icosphere of 327,680 faces, decimated here once to ``--faces``, then each
file stretched and bent differently so that no two are alike) into a temporary mesh folder, then times
``datagen meshes --config C --category blob --split train --count N`` and ``--split val`` as a user runs
them (a subprocess each: import, the check of every mesh, reading, cleaning, decimation above
``--max-faces``, normalisation, the 1024 SPD points, the GLB written). The files are made before the clock
starts. Appends a row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _meshes(folder: Path, n: int, faces: int, fmt: str) -> None:
    import pymeshlab

    base = trimesh.creation.icosphere(subdivisions=7)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(base.vertices, base.faces.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=faces)
    v0, f0 = ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix()
    rng = np.random.default_rng(0)
    for k in range(n):
        a = rng.uniform(0.5, 1.5, 3)
        v = v0 * a
        v[:, 0] += 0.3 * rng.uniform(-1, 1) * v[:, 1] ** 2  # a bend
        data = trimesh.Trimesh(v, f0, process=False).export(file_type=fmt)
        (folder / f"blob{k:02d}.{fmt}").write_bytes(data.encode() if isinstance(data, str) else data)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=int, default=30)
    ap.add_argument("--faces", type=int, default=200_000)
    ap.add_argument("--max-faces", type=int, default=200_000, help="the category's max_faces")
    ap.add_argument("--format", default="obj", choices=("obj", "ply", "stl", "glb"))
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-user-meshes-") as tmp:
        tmp = Path(tmp)
        folder = tmp / "blob"
        folder.mkdir()
        t = time.perf_counter()
        _meshes(folder, args.meshes, args.faces, args.format)
        size = sum(p.stat().st_size for p in folder.iterdir()) / 2**20
        print(f"{args.meshes} {args.format.upper()} files of {args.faces} faces ({size:.0f} MiB) written in "
              f"{time.perf_counter() - t:.1f} s (not timed)")
        n_val = max(1, round(0.2 * args.meshes))
        (folder / "category.yaml").write_text(yaml.safe_dump(
            {"name": "blob", "symmetry": "none", "size": [0.1, 0.3], "max_faces": args.max_faces,
             "val_fraction": n_val / args.meshes}))
        cfg = tmp / "config.yaml"
        data = yaml.safe_load((REPO / "configs" / "default.yaml").read_text())["data"]
        cfg.write_text(yaml.safe_dump({"data": dict(data, categories=[{"meshes": str(folder)}])}))
        times = {}
        for split, count in (("train", args.meshes - n_val), ("val", n_val)):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "datagen.cli", "meshes", "--config", str(cfg), "--category",
                            "blob", "--split", split, "--count", str(count), "--out", str(tmp / "lib")], check=True)
            times[split] = time.perf_counter() - t
        total = sum(times.values())
        import json

        faces = [json.loads(p.read_text())["params"]["faces"] for p in (tmp / "lib").glob("models/*/blob/*/meta.json")]
        print(f"datagen meshes: train {times['train']:.1f} s, val {times['val']:.1f} s, total {total:.1f} s, "
              f"{total / args.meshes:.2f} s a mesh; faces rendered per instance {min(faces)}-{max(faces)}")
    if not args.no_record:
        from bench.record import append_row, load_note

        append_row("user meshes", ["meshes x faces", "format", "max_faces", "datagen meshes (train + val)",
                                   "s a mesh", "note"],
                   [f"{args.meshes} x {args.faces}", args.format, args.max_faces, f"{total:.1f} s",
                    f"{total / args.meshes:.2f}", load_note()])


if __name__ == "__main__":
    main()
