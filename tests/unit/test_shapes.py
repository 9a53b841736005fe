"""Mesh invariants of every category generator: NOCS frame, orientation, closedness, walls."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.categories import CATEGORIES
from datagen.library import generate_instance

INDICES = range(6)


def _all_vertices(shape) -> np.ndarray:
    return np.concatenate([p.vertices for p in shape.parts])


def _part(shape, name):
    return next(p for p in shape.parts if p.name == name)


@pytest.fixture(scope="module")
def instances():
    return {(c, i): generate_instance(c, "train", i, seed=0) for c in CATEGORIES for i in INDICES}


@pytest.mark.parametrize("category", CATEGORIES)
def test_centred_unit_diagonal(instances, category):
    for i in INDICES:
        v = _all_vertices(instances[category, i].shape)
        lo, hi = v.min(0), v.max(0)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert abs(np.linalg.norm(hi - lo) - 1.0) < 1e-9
        np.testing.assert_allclose(instances[category, i].meta.extent, hi - lo, atol=1e-9)


@pytest.mark.parametrize("category", CATEGORIES)
def test_closed_parts_are_watertight_and_outward(instances, category):
    for i in INDICES:
        for part in instances[category, i].shape.parts:
            assert part.closed, f"{category} {part.name} is expected to be closed"
            merged = trimesh.Trimesh(part.vertices, part.faces, process=True)  # merges UV seams
            assert merged.is_watertight, f"{category} {i} part {part.name} is not watertight"
            assert merged.volume > 0, f"{category} {i} part {part.name} faces point inwards"


@pytest.mark.parametrize("category", ["bottle", "can"])
def test_upright_cylinders_along_y(instances, category):
    for i in INDICES:
        ext = instances[category, i].meta.extent
        assert ext[1] > ext[0] and ext[1] > ext[2]
        assert abs(ext[0] - ext[2]) < 1e-3  # round about y
    caps = [_part(instances["bottle", i].shape, "cap") for i in INDICES]
    assert all(c.vertices[:, 1].min() > 0.2 for c in caps)  # the cap is at the top (+y)


def test_bowl_opens_upwards_and_is_hollow(instances):
    for i in INDICES:
        body = _part(instances["bowl", i].shape, "body")
        v = body.vertices
        r = np.hypot(v[:, 0], v[:, 2])
        top, bottom = v[:, 1] > v[:, 1].max() - 0.02, v[:, 1] < v[:, 1].min() + 0.02
        assert r[top].max() > 1.5 * r[bottom].max()
        mesh = trimesh.Trimesh(v, body.faces, process=True)
        assert mesh.volume < 0.5 * mesh.convex_hull.volume  # a shell with walls, not a solid


def test_mug_handle_on_plus_x_and_walls(instances):
    for i in INDICES:
        shape = instances["mug", i].shape
        handle, body = _part(shape, "handle"), _part(shape, "body")
        assert handle.vertices[:, 0].min() > 0 and handle.vertices[:, 0].max() > body.vertices[:, 0].max()
        assert abs(handle.vertices[:, 2]).max() < abs(body.vertices[:, 2]).max()
        mesh = trimesh.Trimesh(body.vertices, body.faces, process=True)
        assert mesh.volume < 0.5 * mesh.convex_hull.volume
        meta = instances["mug", i].meta
        # SPD's mug frame puts the body axis on the origin
        np.testing.assert_allclose(np.asarray(meta.mug_T0)[0], -shape.body_axis_x)
        assert 0.5 < meta.mug_s0 <= 1.0


def test_laptop_lid_rises_at_back_and_leans_back(instances):
    for i in INDICES:
        shape = instances["laptop", i].shape
        base, lid = _part(shape, "base"), _part(shape, "lid")
        assert lid.vertices[:, 1].mean() > base.vertices[:, 1].mean()
        assert base.vertices[:, 1].max() < -0.1  # base flat at the bottom of the box
        assert lid.vertices[:, 0].mean() < 0 < base.vertices[:, 0].mean()  # hinge at -x
        assert lid.vertices[:, 0].min() < base.vertices[:, 0].min() - 1e-3  # leaning back towards -x


def test_camera_lens_looks_along_plus_x(instances):
    for i in INDICES:
        shape = instances["camera", i].shape
        lens, body = _part(shape, "lens"), _part(shape, "body")
        assert lens.vertices[:, 0].max() > body.vertices[:, 0].max() + 0.05
        ext = instances["camera", i].meta.extent
        assert ext[2] > ext[0]  # wider (z) than deep (x, the lens axis), like the reference
        if not any(p.name == "flash" for p in shape.parts):  # a flash on the hot shoe makes it taller
            assert ext[2] > ext[1]


@pytest.mark.parametrize("category", CATEGORIES)
def test_styles_vary_and_scales_realistic(category):
    metas = [generate_instance(category, "train", i, seed=0).meta for i in range(24)]
    assert len({m.style for m in metas}) >= 3
    lo, hi = {"bottle": (0.15, 0.4), "bowl": (0.1, 0.32), "camera": (0.09, 0.3), "can": (0.08, 0.22),
              "laptop": (0.35, 0.65), "mug": (0.1, 0.24)}[category]
    assert all(lo <= m.scale <= hi for m in metas), [m.scale for m in metas]


def test_textures_where_expected(instances):
    for cat, part in [("bottle", "body"), ("can", "body"), ("laptop", "keyboard"), ("laptop", "screen"),
                      ("camera", "lens")]:
        p = _part(instances[cat, 0].shape, part)
        assert p.material.texture is not None and p.uv is not None
        assert p.uv.min() >= 0 and p.uv.max() <= 1
