"""The renderer on hand-made scenes: the camera convention to the pixel, handles, silhouettes."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.backgrounds import R_UP, rigid
from datagen.distractors import DistractorSpec, Material
from datagen.library import MeshLibrary
from datagen.scene import Intrinsics, Layout, Light, PlacedObject, View, look_at

INTR = Intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)
# an OpenCV camera 1 m above the origin looking straight down: x_cam = x, y_cam = -y, z_cam = 1 - z
DOWN = rigid(np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]), (0, 0, 1.0))
LIGHT = (Light("point", (1.0, 1.0, 1.0), 10.0, np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0])),)


@pytest.fixture(scope="module")
def renderer(library):
    from datagen.render import SceneRenderer

    r = SceneRenderer(INTR, znear=0.05, zfar=20.0, library=MeshLibrary(library))
    yield r
    r.close()


def _box(inst_id, x, y, z, thickness=0.002, colour=(0.6, 0.3, 0.2)):
    """A thin distractor box whose top face is at height z, spanning x and y (world ranges)."""
    (x0, x1), (y0, y1) = x, y
    spec = DistractorSpec("box", (x1 - x0, thickness, y1 - y0), Material(colour))
    T = rigid(R_UP, ((x0 + x1) / 2, (y0 + y1) / 2, z - thickness / 2))
    return PlacedObject(inst_id, 0, "00000000", "distractor_box", "distractor", 1.0, T,
                        np.array(spec.dims), "upright", np.zeros((4, 2)), spec)


def _layout(objects, index=0):
    return Layout("train", index, "plane", (1.0, 1.0), (), tuple(objects), None, 0, 0)


def _view(world_T_cam, ambient=0.4):
    return View(world_T_cam, LIGHT, ambient, 0, True)


def _u_to_x(u, z=0.5):  # world x of image column coordinate u on the plane at camera depth z
    return (u - INTR.cx) * z / INTR.fx


def _v_to_y(v, z=0.5):  # world y (= -y_cam) of image row coordinate v
    return -(v - INTR.cy) * z / INTR.fy


def test_pixel_centres_follow_the_opencv_convention(renderer):
    """Edges at known sub-pixel positions cover exactly the pixels whose centres they enclose.

    Box 1 spans u in [20.25, 60.25], v in [10.75, 30.75]; box 2 u in [100.75, 140.75], v in [70.25, 100.25]
    (fractions .25 and .75, so a half-pixel error in either direction changes the coverage).
    """
    a = _box(1, (_u_to_x(20.25), _u_to_x(60.25)), (_v_to_y(30.75), _v_to_y(10.75)), 0.5)
    b = _box(2, (_u_to_x(100.75), _u_to_x(140.75)), (_v_to_y(100.25), _v_to_y(70.25)), 0.5)
    res = renderer.render(_layout([a, b]), _view(DOWN), {})
    expect = np.zeros((120, 160), np.uint8)
    expect[11:31, 21:61] = 1
    expect[71:101, 101:141] = 2
    assert np.array_equal(res.inst, expect)
    assert np.allclose(res.depth[expect > 0], 0.5, atol=2e-5)
    assert np.all(res.depth[expect == 0] == 0)
    assert res.color[expect > 0].mean() > 20 and res.color[expect == 0].max() == 0
    assert res.px_all == {1: 800, 2: 1200}
    assert res.bbox_all == {1: (21, 11, 40, 20), 2: (101, 71, 40, 30)}


def test_visible_fraction_counts_the_unoccluded_silhouette(renderer):
    far = _box(1, (-0.1, 0.1), (-0.1, 0.1), 0.3, thickness=0.05)
    near = _box(2, (0.0, 0.2), (-0.05, 0.05), 0.5, thickness=0.05, colour=(0.2, 0.5, 0.8))
    both = renderer.render(_layout([far, near], index=1), _view(DOWN), {})
    alone = renderer.render(_layout([far], index=2), _view(DOWN), {})
    visible = int((both.inst == 1).sum())
    assert 0 < visible < both.px_all[1]
    assert both.px_all[1] == int((alone.inst == 1).sum())
    assert both.px_all[2] == int((both.inst == 2).sum())


def _mug(library):
    lib = MeshLibrary(library)
    meta = lib.instances("train", "mug")[0]
    h = meta.scale * meta.extent[1] / 2
    obj = PlacedObject(1, 6, meta.synset, meta.model_id, "mug", meta.scale, rigid(R_UP, (0, 0, h)),
                       np.array(meta.extent), "upright", np.zeros((4, 2)))
    return meta, obj, h


def test_handle_pixels_are_what_the_camera_sees(renderer, library):
    """The mug's handle is on its model +x, here world +x: seen from the side it shows, from -x it hides."""
    meta, mug, h = _mug(library)
    metas = {meta.model_id: meta}
    layout = _layout([mug], index=3)
    target = np.array([0, 0, h])
    front = renderer.render(layout, _view(look_at(np.array([0.1, 0.45, h + 0.05]), target)), metas)
    back = renderer.render(layout, _view(look_at(np.array([-0.45, 0.02, h + 0.02]), target)), metas)
    assert front.handle.sum() > 30 and np.all(front.inst[front.handle] == 1)
    assert (back.inst == 1).sum() > 200 and back.handle.sum() == 0
    # the independent NOCS pass agrees: handle pixels have NOCS x beyond the body (coord R = x + 0.5)
    x_handle = front.nocs[front.handle][:, 0] / 255.0 - 0.5
    assert np.median(x_handle) > 0.15


def test_nocs_pass_covers_exactly_the_instance_pixels(renderer, library):
    meta, mug, h = _mug(library)
    res = renderer.render(_layout([mug], index=4),
                          _view(look_at(np.array([0.2, -0.25, 0.3]), np.array([0, 0, h]))),
                          {meta.model_id: meta})
    inst = res.inst == 1
    assert inst.sum() > 200
    assert np.all(res.nocs[~inst] == 0)
    assert (res.nocs[inst].max(1) > 0).all()


def test_bad_renderer_arguments():
    from datagen.render import SceneRenderer, nocs_colours

    with pytest.raises(ValueError, match="znear"):
        SceneRenderer(INTR, znear=0.0)
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        nocs_colours(np.zeros((4, 2)))
    c = nocs_colours(np.array([[0.5, -0.5, 0.25]]))
    assert np.allclose(c, [[1.0, 0.0, 0.25, 1.0]])


def test_px_count_all_is_each_object_rendered_alone(tiny_config):
    """BOP's px_count_all of every object of real frames equals its pixel count rendered alone."""
    from datagen.frame_maker import FrameMaker
    from datagen.scene import sample_view

    maker = FrameMaker(tiny_config, splits=["train"])
    try:
        checked = 0
        for index in (0, 3, 11):
            layout = maker.layout("train", index // tiny_config.scene.frames_per_layout)
            view = sample_view(tiny_config, layout, index, maker.intr)
            res = maker.renderer.render(layout, view, maker.metas)
            for k, obj in enumerate(layout.objects):
                alone = Layout("train", 1000 + 100 * index + k, "plane", layout.support_size, (), (obj,),
                               None, 0, 0)
                ids = maker.renderer.render(alone, view, maker.metas).inst
                assert res.px_all[obj.inst_id] == int((ids == obj.inst_id).sum())
                assert int((res.inst == obj.inst_id).sum()) <= res.px_all[obj.inst_id]
                checked += 1
        assert checked >= 9
    finally:
        maker.renderer.close()


def test_uniforms_set_at_known_locations_hold_what_pyrenders_own_setter_sets(renderer):
    """Every active uniform of every program a frame used, set by pyrender's ``set_uniform`` and by the
    renderer's (locations looked up once): GL holds the same values afterwards, for floats, vectors, matrices,
    ints and unsigned ints; an unknown name is skipped by both."""
    from datagen.gl_context import GL, _set_uniform_at_known_location, pyrender

    renderer.render(_layout([_box(1, (-0.1, 0.1), (-0.1, 0.1), 0.2)]), _view(DOWN), {})
    rng = np.random.default_rng(0)
    shapes = {GL.GL_FLOAT: (), GL.GL_FLOAT_VEC2: (2,), GL.GL_FLOAT_VEC3: (3,), GL.GL_FLOAT_VEC4: (4,),
              GL.GL_FLOAT_MAT4: (4, 4), GL.GL_FLOAT_MAT3: (3, 3), GL.GL_INT: "int", GL.GL_BOOL: "int",
              GL.GL_SAMPLER_2D: "int", GL.GL_SAMPLER_CUBE: "int", GL.GL_UNSIGNED_INT: "uint"}
    renderer._r._platform.make_current()
    checked = 0
    try:
        for program in renderer._r._renderer._program_cache._stable.values():
            pid = program._program_id
            program._bind()
            for i in range(GL.glGetProgramiv(pid, GL.GL_ACTIVE_UNIFORMS)):
                raw, size, kind = GL.glGetActiveUniform(pid, i)
                name = raw.decode() if isinstance(raw, bytes) else str(raw)
                shape = shapes.get(kind)
                if shape is None or size != 1:
                    continue
                if shape == "int":
                    value, read = int(rng.integers(0, 5)), GL.glGetUniformiv
                elif shape == "uint":
                    value, read = np.array([int(rng.integers(0, 5))], np.uint32), GL.glGetUniformuiv
                elif shape == ():
                    value, read = float(rng.random()), GL.glGetUniformfv
                else:
                    value, read = rng.random(shape), GL.glGetUniformfv
                out = []
                for setter in (pyrender.shader_program.ShaderProgram.set_uniform, _set_uniform_at_known_location):
                    setter(program, name, value * 0 if isinstance(value, np.ndarray) else type(value)(0))
                    setter(program, name, value)
                    buf = np.zeros(16, np.uint32 if read is GL.glGetUniformuiv else
                                   np.int32 if read is GL.glGetUniformiv else np.float32)
                    read(pid, GL.glGetUniformLocation(pid, name), buf)
                    out.append(buf)
                np.testing.assert_array_equal(out[0], out[1], err_msg=name)
                checked += 1
            _set_uniform_at_known_location(program, "no_such_uniform", 1.0)
            program._unbind()
    finally:
        renderer._r._platform.make_uncurrent()
    assert checked >= 20



def test_a_value_the_program_holds_is_not_sent_again(renderer, monkeypatch):
    """The renderer's setter skips a call that would send the value the program already holds, and sends every
    change: after 0.3125, 0.3125, 0.5625, 0.3125 (values no frame sets) GL holds 0.3125, in three calls."""
    from datagen.gl_context import GL, _set_uniform_at_known_location

    renderer.render(_layout([_box(1, (-0.1, 0.1), (-0.1, 0.1), 0.2)], index=7), _view(DOWN), {})
    renderer._r._platform.make_current()
    try:
        for program in renderer._r._renderer._program_cache._stable.values():
            pid = program._program_id
            names = [GL.glGetActiveUniform(pid, i) for i in range(GL.glGetProgramiv(pid, GL.GL_ACTIVE_UNIFORMS))]
            floats = [n.decode() if isinstance(n, bytes) else str(n) for n, size, kind in names
                      if kind == GL.GL_FLOAT and size == 1]
            if floats:
                break
        else:
            raise AssertionError("no program of the frame has a float uniform")
        program._bind()
        calls = []
        send = GL.glUniform1f
        monkeypatch.setattr(GL, "glUniform1f", lambda *a: (calls.append(a[1]), send(*a)))
        for v in (0.3125, 0.3125, 0.5625, 0.3125):
            _set_uniform_at_known_location(program, floats[0], v)
        held = np.zeros(1, np.float32)
        GL.glGetUniformfv(pid, GL.glGetUniformLocation(pid, floats[0]), held)
        program._unbind()
    finally:
        renderer._r._platform.make_uncurrent()
    assert calls == [0.3125, 0.5625, 0.3125] and held[0] == 0.3125


def _frames_both_ways(renderer, layout, view, metas):
    out = []
    for merge in (True, False):
        renderer.merge_passes = merge
        try:
            out.append(renderer.render(layout, view, metas))
        finally:
            renderer.merge_passes = True
    return out


def _assert_same_frame(a, b):
    for key in ("color", "depth", "inst", "handle", "nocs"):
        x, y = getattr(a, key), getattr(b, key)
        assert x.dtype == y.dtype and np.array_equal(x, y), key
    assert (a.px_all, a.bbox_all) == (b.px_all, b.bbox_all)


def test_the_merged_ids_nocs_pass_gives_the_two_passes_bytes(tiny_config):
    """Real frames (props, distractors, mugs' handles, occlusions): ids, handle, depth and NOCS of the one flat
    pass whose alpha codes the instance are, byte for byte, what the SEG pass and the NOCS pass give."""
    from datagen.frame_maker import FrameMaker
    from datagen.scene import sample_view

    maker = FrameMaker(tiny_config, splits=["train", "val"])
    try:
        seen = {"handle": 0, "distractor": 0, "props": 0}
        for split, index in (("train", 0), ("train", 5), ("train", 13), ("val", 2), ("val", 7)):
            layout = maker.layout(split, index // tiny_config.scene.frames_per_layout)
            view = sample_view(tiny_config, layout, index, maker.intr)
            merged, two = _frames_both_ways(maker.renderer, layout, view, maker.metas)
            assert "pass_ids_nocs_depth" in merged.times and "pass_ids_depth" in two.times
            _assert_same_frame(merged, two)
            seen["handle"] += int(merged.handle.sum())
            seen["distractor"] += sum(o.distractor is not None and (merged.inst == o.inst_id).any()
                                      for o in layout.objects)
            seen["props"] += bool(layout.props)
        assert all(seen.values()), seen
    finally:
        maker.renderer.close()


def test_a_mesh_under_two_objects_takes_the_two_passes(renderer, library):
    """One library instance placed twice shares its materials, so one alpha cannot tell the two apart: the
    layout gets the two passes, and each copy its own ids."""
    meta, mug, h = _mug(library)
    twin = PlacedObject(2, 6, meta.synset, meta.model_id, "mug", meta.scale, rigid(R_UP, (0.25, 0, h)),
                        np.array(meta.extent), "upright", np.zeros((4, 2)))
    layout = _layout([mug, twin], index=5)
    res = renderer.render(layout, _view(look_at(np.array([0.12, -0.6, 0.35]), np.array([0.12, 0, h]))),
                          {meta.model_id: meta})
    assert "pass_ids_depth" in res.times and "pass_ids_nocs_depth" not in res.times
    assert (res.inst == 1).sum() > 100 and (res.inst == 2).sum() > 100
    single = renderer.render(_layout([mug], index=6), _view(DOWN), {meta.model_id: meta})
    assert "pass_ids_nocs_depth" in single.times
