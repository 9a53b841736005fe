"""datagen/mesh_import.py on its own: texture coordinates stay with their corners when the cleaning turns faces."""

from __future__ import annotations

import numpy as np
from PIL import Image
from scipy.spatial import cKDTree


def _turned_sheet(folder, n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """An open textured sheet (OBJ, uv = (x, z) at each vertex) with every other face wound the other way."""
    xs, zs = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.stack([xs.ravel(), 0.3 * np.sin(3 * xs.ravel()) * zs.ravel(), zs.ravel()], 1)
    uv = np.stack([xs.ravel(), zs.ravel()], 1)
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            f += [[a, b, d], [a, d, c]]
    f = np.array(f)
    f[::2] = f[::2, ::-1]
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(folder / "t.png")
    (folder / "m.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd t.png\n")
    lines = ["mtllib m.mtl", *("v {:f} {:f} {:f}".format(*p) for p in v), *("vt {:f} {:f}".format(*t) for t in uv),
             "usemtl a"]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in face) for face in f]
    (folder / "m.obj").write_text("\n".join(lines) + "\n")
    return v, uv


def test_turned_faces_keep_each_corners_texture_coordinate(tmp_path, monkeypatch):
    import datagen.mesh_import as mi

    v, uv = _turned_sheet(tmp_path)
    (part,) = mi.import_mesh(tmp_path / "m.obj").parts
    assert part.double_sided and part.uv is not None
    nearest = cKDTree(v).query(part.vertices)[1]
    assert np.abs(part.uv - uv[nearest]).max() < 1e-6  # every vertex keeps the file's coordinate
    # pymeshlab's own turn alone leaves them behind (what the carrying mends)
    monkeypatch.setattr(mi, "_carry_wedges", lambda ms, before, coloured: ms)
    mi._import_cached.cache_clear()
    (raw,) = mi.import_mesh(tmp_path / "m.obj").parts
    mi._import_cached.cache_clear()
    assert np.abs(raw.uv - uv[cKDTree(v).query(raw.vertices)[1]]).max() > 0.1
