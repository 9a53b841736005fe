"""Scene sampling as plain data: purity, stable resting poses, no interpenetration, viewpoints."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from common.errors import UserError
from datagen.categories import CLASS_IDS, SYNSETS
from datagen.dataset_config import dataset_config_from_dict
from datagen.distractors import primitive_mesh
from datagen.library import InstanceMeta
from datagen.scene import (
    Intrinsics,
    ModelGeometry,
    frame_rng,
    is_stable,
    look_at,
    projected_box,
    sample_layout,
    sample_view,
    spd_box_limits,
)

# Simple stand-ins for library instances, in the NOCS convention (y up, tight box centred, diagonal 1).
SHAPES = {
    "bottle": ("cylinder", (0.12, 0.9)),
    "can": ("cylinder", (0.2, 0.8)),
    "bowl": ("cylinder", (0.33, 0.3)),
    "mug": ("cylinder", (0.25, 0.6)),
    "camera": ("box", (0.8, 0.45, 0.3)),
    "laptop": ("box", (0.65, 0.35, 0.65)),
}


def _normalised(shape, dims):
    v = primitive_mesh(shape, dims)[0]
    v = v - (v.min(0) + v.max(0)) / 2
    return v / np.linalg.norm(v.max(0) - v.min(0))


def _pool(categories=tuple(SHAPES), per_category=2):
    pool, geom = [], {}
    for cat in categories:
        v = _normalised(*SHAPES[cat])
        for i in range(per_category):
            mid = f"{cat}_t_{i}"
            meta = InstanceMeta(model_id=mid, category=cat, class_id=CLASS_IDS[cat], synset=SYNSETS[cat],
                                split="train", index=i, seed=0, style="test", scale=0.15 + 0.05 * i,
                                extent=tuple(float(x) for x in np.ptp(v, axis=0)), mug_T0=None, mug_s0=None,
                                params={})
            pool.append(meta)
            geom[mid] = ModelGeometry.from_vertices(v)
    return pool, lambda m: geom[m.model_id]


def _cfg(**scene):
    return dataset_config_from_dict({"meshes": "unused", "splits": {"train": {"frames": 100}},
                                     "scene": scene}, "test")


INTR = Intrinsics(640, 480, 577.5, 577.5, 319.5, 239.5)


def _world_hull(obj, geometry, meta):
    pts = geometry(meta).hull * obj.scale
    return pts @ obj.world_T_obj[:3, :3].T + obj.world_T_obj[:3, 3]


def _polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex polygons given by points (N, 2)."""
    pa, pb = a[ConvexHull(a).vertices], b[ConvexHull(b).vertices]
    for poly in (pa, pb):
        edges = np.roll(poly, -1, axis=0) - poly
        for e in edges:
            n = np.array([-e[1], e[0]])
            if (pa @ n).max() < (pb @ n).min() or (pb @ n).max() < (pa @ n).min():
                return False
    return True


def test_frame_rng_streams_are_pure_and_distinct():
    a = frame_rng(0, "train", 5, 1).random(4)
    assert np.array_equal(a, frame_rng(0, "train", 5, 1).random(4))
    for other in (frame_rng(1, "train", 5, 1), frame_rng(0, "val", 5, 1), frame_rng(0, "train", 6, 1),
                  frame_rng(0, "train", 5, 2)):
        assert not np.array_equal(a, other.random(4))
    with pytest.raises(ValueError, match="split"):
        frame_rng(0, "nope", 0, 1)


def test_layout_is_a_pure_function_of_its_index():
    pool, geometry = _pool()
    cfg = _cfg()
    a, b = sample_layout(cfg, "train", 3, pool, geometry), sample_layout(cfg, "train", 3, pool, geometry)
    assert [o.model_id for o in a.objects] == [o.model_id for o in b.objects]
    for oa, ob in zip(a.objects, b.objects):
        assert np.array_equal(oa.world_T_obj, ob.world_T_obj)
    assert [p.name for p in a.props] == [p.name for p in b.props]
    assert all(np.array_equal(p.world_T_prop, q.world_T_prop) for p, q in zip(a.props, b.props))
    c = sample_layout(cfg, "train", 4, pool, geometry)
    assert [o.model_id for o in c.objects] != [o.model_id for o in a.objects] or not np.array_equal(
        c.objects[0].world_T_obj, a.objects[0].world_T_obj)


@pytest.mark.parametrize("index", range(8))
def test_objects_rest_on_the_support_without_interpenetration(index):
    pool, geometry = _pool()
    metas = {m.model_id: m for m in pool}
    cfg = _cfg(max_objects=10, min_objects=6, max_distractors=3)
    layout = sample_layout(cfg, "train", index, pool, geometry)
    assert 6 <= len(layout.instances) <= 10
    ids = [o.inst_id for o in layout.objects]
    assert ids == list(range(1, len(ids) + 1))
    sx, sy = layout.support_size
    hulls = []
    for obj in layout.objects:
        R = obj.world_T_obj[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
        if obj.distractor is None:
            pts = _world_hull(obj, geometry, metas[obj.model_id])
        else:
            v = primitive_mesh(obj.distractor.shape, obj.distractor.dims, segments=16)[0]
            pts = v @ R.T + obj.world_T_obj[:3, 3]
        assert abs(pts[:, 2].min()) < 1e-9, "the lowest point touches the support plane"
        assert np.all(np.abs(pts[:, 0]) <= sx / 2 + 1e-9) and np.all(np.abs(pts[:, 1]) <= sy / 2 + 1e-9)
        hulls.append(pts[:, :2])
    for i in range(len(hulls)):
        for j in range(i + 1, len(hulls)):
            assert not _polygons_overlap(hulls[i], hulls[j]), f"objects {i + 1} and {j + 1} interpenetrate"


def test_only_bottles_and_cans_lie_on_their_side():
    pool, geometry = _pool()
    cfg = _cfg(lying_probability=1.0, min_objects=8, max_objects=10)
    seen = set()
    for index in range(6):
        for obj in sample_layout(cfg, "train", index, pool, geometry).instances:
            y_world = obj.world_T_obj[:3, 1]  # where the model's up axis points
            if obj.category in ("bottle", "can"):
                assert obj.rest == "side" and abs(y_world[2]) < 1e-9
                seen.add(obj.category)
            else:
                assert obj.rest == "upright" and np.isclose(y_world[2], 1.0)
    assert seen, "some bottle or can was drawn"


def test_stability_of_resting_poses():
    cyl = primitive_mesh("cylinder", (0.05, 0.3))[0]
    lying = cyl[:, [1, 0, 2]]  # axis along x, resting on its side
    lying = lying - [0, 0, lying[:, 2].min()]
    assert is_stable(lying, lying.mean(0), tol=0.002)
    cone = primitive_mesh("cone", (0.05, 0.2))[0]
    on_apex = cone * [1, -1, 1]  # apex down
    on_apex = on_apex[:, [0, 2, 1]]
    # a point contact carries nothing off it
    assert not is_stable(on_apex, np.array([0.01, 0.0, 0.1]), tol=0.002)
    box = primitive_mesh("box", (0.2, 0.1, 0.3))[0][:, [0, 2, 1]]
    assert is_stable(box, np.zeros(3), tol=0.002)
    assert not is_stable(box, np.array([0.2, 0.0, 0.0]), tol=0.002)


def test_impossible_placement_is_a_user_error():
    pool, geometry = _pool()
    cfg = _cfg(support_size=(0.05, 0.06), min_objects=3, max_objects=3, layout_retries=2)
    with pytest.raises(UserError, match="data.scene.min_objects") as e:
        sample_layout(cfg, "train", 0, pool, geometry)
    assert "\n" not in str(e.value)


def test_objects_that_do_not_fit_are_skipped_and_counted():
    pool, geometry = _pool()
    cfg = _cfg(support_size=(0.3, 0.3), min_objects=1, max_objects=12, max_distractors=0, placement_tries=20)
    layouts = [sample_layout(cfg, "train", i, pool, geometry) for i in range(6)]
    assert any(lay.skipped > 0 for lay in layouts)
    for lay in layouts:
        assert len(lay.instances) >= 1


def test_look_at_is_an_opencv_camera():
    T = look_at(np.array([1.0, -2.0, 1.5]), np.array([0.1, 0.2, 0.0]))
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    p_cam = R.T @ (np.array([0.1, 0.2, 0.0]) - T[:3, 3])
    assert np.allclose(INTR.project(p_cam[None]), [[INTR.cx, INTR.cy]])
    assert R[2, 1] < 0, "image y (down) points away from world up"
    with pytest.raises(ValueError, match="parallel"):
        look_at(np.array([0.0, 0.0, 1.0]), np.zeros(3))


def test_views_are_pure_keep_spd_boxes_and_look_at_the_objects():
    pool, geometry = _pool()
    cfg = _cfg()
    layout = sample_layout(cfg, "train", 0, pool, geometry)
    max_w, max_h = spd_box_limits(INTR.width, INTR.height)
    for i in range(10):
        v = sample_view(cfg, layout, i, INTR)
        again = sample_view(cfg, layout, i, INTR)
        assert np.array_equal(v.world_T_cam, again.world_T_cam) and len(v.lights) == len(again.lights)
        assert 1 <= len(v.lights) <= 4 and 0.2 <= v.ambient <= 0.5
        eye = v.world_T_cam[:3, 3]
        assert eye[2] > 0.1, "the camera is above the support"
        cam_T_world = np.linalg.inv(v.world_T_cam)
        in_view = 0
        for obj in layout.instances:
            box = projected_box(obj, cam_T_world, INTR)
            if box is not None:
                in_view += 1
                if v.spd_boxes_ok:
                    assert box[2] - box[0] <= max_w and box[3] - box[1] <= max_h
        assert in_view >= 1
    assert not np.array_equal(sample_view(cfg, layout, 1, INTR).world_T_cam,
                              sample_view(cfg, layout, 2, INTR).world_T_cam)


def test_room_clutter_stays_out_of_the_camera_region():
    pool, geometry = _pool()
    cfg = _cfg()
    reach = cfg.camera.distance[1] + 3 * cfg.camera.lookat_jitter
    for i in range(4):
        layout = sample_layout(cfg, "train", i, pool, geometry)
        assert layout.support in ("table", "floor")
        for p in layout.props:
            if p.name.startswith("clutter"):
                assert np.hypot(*p.world_T_prop[:2, 3]) > reach


def test_model_geometry_validates_and_finds_the_centroid():
    v = primitive_mesh("box", (0.2, 0.4, 0.6))[0] + [1.0, 2.0, 3.0]
    g = ModelGeometry.from_vertices(v)
    assert np.allclose(g.centroid, [1.0, 2.0, 3.0]) and len(g.hull) == 8
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        ModelGeometry.from_vertices(np.zeros((3, 3)))
