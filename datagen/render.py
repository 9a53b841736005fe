"""The renderer: a scene (scene.py) -> colour, depth, instance ids, handle pixels, NOCS, visibility.

pyrender and PyOpenGL's ``GL`` come from gl_context.py, which sets ``PYOPENGL_PLATFORM`` before
pyrender is imported (``osmesa`` unless the user chose another platform, e.g. ``egl`` on a machine
with a GPU) and holds the patches of pyrender's behaviour that the renderer installs.

Frames and conventions. The camera is OpenCV's (x right, y down, z forward, metres); pyrender's
is OpenGL's (y up, z backward), converted here once: ``world_T_gl = world_T_cam @ diag(1, -1, -1, 1)``.
OpenCV intrinsics put pixel centres at integer coordinates, OpenGL at half-integers, so the GL
camera gets (cx + 0.5, cy + 0.5): then back-projecting pixel (u, v) with the OpenCV formula
hits the surface point rendered at that pixel's centre.

Passes per frame, all at full resolution into one reused OffscreenRenderer:
  1. colour: lit PBR render (materials, textures, random lights, ambient).
  2. ids + NOCS + depth, one flat (unlit) pass: each instance carries vertex colours = its NOCS
     coordinates in the coord-file encoding (x + 0.5, y + 0.5, 0.5 - z), and its materials'
     alpha codes the instance: 2 id + 1 on a mug's "handle" part, 2 id elsewhere; room props
     255, nothing 0. Perspective-correct interpolation makes the colour at a pixel centre the
     exact NOCS of the surface point there (8-bit rounding only); the depth of this pass is the
     frame's depth. A layout this cannot code (over 126 objects, or one mesh under two objects)
     gets the same images from two passes: ids + depth (``RenderFlags.SEG``, R = id, G = 1 on a
     handle, props white), then NOCS without the props; both vertex shaders compute the position
     as P V M x, so the two ways give the same bytes (a test holds them to it).
  3. silhouettes (for the visible fraction): objects whose conservative image boxes overlap
     another object's are re-rendered unoccluded, several at a time when their boxes are disjoint.
A part marked double-sided (glTF's ``doubleSided``: an open surface of a user's mesh) is drawn from
both sides in every pass, as a second copy with its faces and normals turned; procedural parts are closed.
Multisampling is off in passes 2-3 (on OSMesa there is none; on EGL it is switched off), so ids,
depth and NOCS of a pixel come from the same surface point.

Caches: the renderer keeps one pyrender scene; a layout's props and objects are added once and
reused for every frame of that layout; per-instance meshes (colour and NOCS) are cached across
layouts (bounded LRU).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from common.errors import UserError
from datagen.backgrounds import Prop
from datagen.distractors import Material, primitive_mesh
from datagen.gl_context import (
    _OPENGL_FIRST,
    GL,
    _read_colour,
    _read_front_rgba,
    _Scene,
    _single_sample,
    _StableProgramCache,
    pyrender,
)
from datagen.scene import Intrinsics, Layout, ModelGeometry, PlacedObject, View, projected_box

GL_T_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes -> OpenGL camera axes (an involution)
PROP_SEG = (255, 255, 255)
MAX_INSTANCES = 254
MAX_CODED_INSTANCES = 126  # the merged pass's alpha 2 id + handle stays under the props' 255
HANDLE_PART = "handle"


@dataclass
class RenderResult:
    """Everything the passes give for one frame."""

    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 = nothing rendered
    inst: np.ndarray  # (H, W) uint8 instance ids, 0 = no object
    handle: np.ndarray  # (H, W) bool: a mug's handle part is what the pixel sees
    nocs: np.ndarray  # (H, W, 3) uint8 RGB coord encoding, 0 off-instance
    px_all: dict[int, int]  # inst id -> pixels of its unoccluded silhouette inside the image
    bbox_all: dict[int, tuple[int, int, int, int]]  # inst id -> silhouette box (x, y, w, h), BOP style
    times: dict[str, float] = field(default_factory=dict)  # seconds per stage


@dataclass
class InstanceAssets:
    """Cached per library instance: meshes for the colour and NOCS passes, and its geometry."""

    colour: list[tuple[str, pyrender.Mesh]]  # (part group "body" or "handle", mesh)
    nocs: list[tuple[str, pyrender.Mesh]]
    geometry: ModelGeometry  # NOCS units
    nocs_size: np.ndarray  # (3,) 2 * max |p| per axis over the vertices, NOCS units


def _material(m: Material) -> pyrender.MetallicRoughnessMaterial:
    kwargs = {}
    if m.texture is not None:
        kwargs["baseColorTexture"] = pyrender.Texture(source=m.texture, source_channels="RGB")
    return pyrender.MetallicRoughnessMaterial(baseColorFactor=[*m.base_color, 1.0], metallicFactor=m.metallic,
                                              roughnessFactor=m.roughness, **kwargs)


def primitive_pyrender_mesh(shape: str, dims: tuple[float, ...], material: Material) -> pyrender.Mesh:
    """A pyrender mesh of a primitive (distractor or prop) in its local frame."""
    v, f, n, uv = primitive_mesh(shape, dims)
    tex = uv / material.texture_scale if material.texture is not None else None
    prim = pyrender.Primitive(positions=v.astype(np.float32), normals=n.astype(np.float32), indices=f,
                              texcoord_0=None if tex is None else tex.astype(np.float32),
                              material=_material(material))
    return pyrender.Mesh([prim])


def nocs_colours(vertices: np.ndarray) -> np.ndarray:
    """Vertex colours (V, 4) float32 that encode NOCS as the coord file does: (x + .5, y + .5, .5 - z, 1)."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got {v.shape}")
    c = np.empty((len(v), 4), dtype=np.float32)
    c[:, 0] = v[:, 0] + 0.5
    c[:, 1] = v[:, 1] + 0.5
    c[:, 2] = 0.5 - v[:, 2]
    c[:, 3] = 1.0
    return c


def load_instance_assets(library, meta) -> InstanceAssets:
    """Loads a library instance's parts into pyrender meshes: lit PBR ones and NOCS-coloured flat ones."""
    scene = library.load_scene(meta)
    groups: dict[str, list] = {"body": [], "handle": []}
    nocs_groups: dict[str, list] = {"body": [], "handle": []}
    allv = []
    for node in sorted(scene.graph.nodes_geometry):
        T, geom_name = scene.graph[node]
        mesh = scene.geometry[geom_name]
        v = np.asarray(mesh.vertices, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        f = np.asarray(mesh.faces, dtype=np.int64)
        if len(f) == 0:
            continue
        allv.append(v)
        normals = np.asarray(mesh.vertex_normals, dtype=np.float64) @ T[:3, :3].T
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        mat = getattr(mesh.visual, "material", None)
        factor = np.array([255, 255, 255, 255], dtype=np.float64)
        metallic, roughness, texture, uv = 0.0, 0.5, None, None
        if mat is not None:
            if getattr(mat, "baseColorFactor", None) is not None:
                raw = np.asarray(mat.baseColorFactor)
                unit = raw.dtype.kind == "f" and raw.max() <= 1.0
                factor = raw.astype(np.float64) * (255.0 if unit else 1.0)
            if getattr(mat, "metallicFactor", None) is not None:
                metallic = float(mat.metallicFactor)
            if getattr(mat, "roughnessFactor", None) is not None:
                roughness = float(mat.roughnessFactor)
            img = getattr(mat, "baseColorTexture", None)
            if img is not None and getattr(mesh.visual, "uv", None) is not None:
                texture = np.asarray(img.convert("RGB"))
                uv = np.asarray(mesh.visual.uv, dtype=np.float32)
        kwargs = {}
        if texture is not None:
            kwargs["baseColorTexture"] = pyrender.Texture(source=texture, source_channels="RGB")
        material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=(factor / 255.0).tolist(), metallicFactor=metallic, roughnessFactor=roughness,
            **kwargs)
        group = "handle" if geom_name == HANDLE_PART or geom_name.startswith(HANDLE_PART + "_") else "body"
        colors = getattr(mesh.visual, "vertex_attributes", {}).get("color")
        colors = None if colors is None else np.asarray(colors, np.float32)[:, :4] / 255.0
        # an open part (glTF doubleSided) is drawn from both sides: a second copy, its faces and normals
        # turned, so that culling shows whichever side faces the camera, lit from that side
        sides = [(f, normals), (f[:, ::-1], -normals)] if getattr(mat, "doubleSided", False) else [(f, normals)]
        for faces, nrm in sides:
            groups[group].append(pyrender.Primitive(positions=v.astype(np.float32), normals=nrm.astype(np.float32),
                                                    texcoord_0=uv, color_0=colors, indices=faces, material=material))
            nocs_groups[group].append(pyrender.Primitive(
                positions=v.astype(np.float32), color_0=nocs_colours(v), indices=faces,
                material=pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0])))
    if not allv:
        raise UserError(f"mesh of {meta.model_id} has no triangles")
    allv = np.concatenate(allv)
    colour = [(g, pyrender.Mesh(p)) for g, p in groups.items() if p]
    nocs = [(g, pyrender.Mesh(p)) for g, p in nocs_groups.items() if p]
    return InstanceAssets(colour, nocs, ModelGeometry.from_vertices(allv), 2 * np.abs(allv).max(0))


def _material_alphas(coded: list[tuple[pyrender.Mesh, float]]) -> list[tuple[pyrender.Material, float]] | None:
    """Each material of the merged pass with its instance code; None when one material would need two codes
    (a library mesh under two objects of a layout)."""
    out: dict[int, tuple[pyrender.Material, float]] = {}
    for mesh, alpha in coded:
        for prim in mesh.primitives:
            known = out.setdefault(id(prim.material), (prim.material, alpha))
            if known[1] != alpha:
                return None
    return list(out.values())


def _light_pose(direction: np.ndarray) -> np.ndarray:
    """A pose whose -z axis points along ``direction`` (pyrender's directional lights shine along -z)."""
    z = -np.asarray(direction, dtype=np.float64)
    z /= np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    return pose


def _boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])


class SceneRenderer:
    """One OpenGL context and pyrender scene, reused for every frame a process renders."""

    def __init__(self, intr: Intrinsics, znear: float = 0.05, zfar: float = 20.0, library=None,
                 cache_size: int = 96):
        if znear <= 0 or zfar <= znear:
            raise ValueError(f"need 0 < znear < zfar, got znear={znear}, zfar={zfar}")
        self.intr = intr
        self.library = library
        self._single_sample = os.environ.get("PYOPENGL_PLATFORM") != "osmesa"
        try:
            self._r = pyrender.OffscreenRenderer(intr.width, intr.height)
        except Exception as e:  # a missing libOSMesa / EGL device shows up here
            hint = ("OpenGL was imported before datagen.render could choose its platform: import "
                    "datagen.render first" if _OPENGL_FIRST else
                    "install libosmesa6 (or set PYOPENGL_PLATFORM=egl on a GPU machine)")
            platform = os.environ.get("PYOPENGL_PLATFORM")
            raise UserError(f"cannot create an OpenGL context with PYOPENGL_PLATFORM={platform} "
                            f"({type(e).__name__}: {e}); {hint}") from None
        self._r._renderer._program_cache = _StableProgramCache()
        # pyrender draws nodes far to near in the iteration order of a set (node ids), so nodes at
        # equal distance (the parts of one object) are drawn in an order that differs between
        # processes, and coplanar faces then differ in a pixel or two. Ours: near to far (early
        # depth tests shade less), ties in insertion order: the same scene gives the same bytes.
        self._r._renderer._sorted_mesh_nodes = self._sorted_mesh_nodes
        self._order: dict[pyrender.Node, int] = {}
        self._scene = _Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.3, 0.3, 0.3])
        cam = pyrender.IntrinsicsCamera(intr.fx, intr.fy, intr.cx + 0.5, intr.cy + 0.5, znear=znear,
                                        zfar=zfar)
        self._cam_node = self._scene.add(cam, pose=np.eye(4))
        self._cache: OrderedDict[str, InstanceAssets] = OrderedDict()
        self._cache_size = int(cache_size)
        self._layout_key = None
        self._nodes: list[pyrender.Node] = []
        self._light_nodes: list[pyrender.Node] = []
        self._colour_meshes: list[pyrender.Mesh] = []
        self._nocs_meshes: list[pyrender.Mesh] = []
        self._seg: dict[pyrender.Node, tuple[int, int, int]] = {}
        self._obj_nodes: dict[int, list[pyrender.Node]] = {}
        self._id_alphas: list[tuple[pyrender.Material, float]] | None = None
        self.merge_passes = True  # ids + NOCS + depth in one pass where the layout allows it
        self._room: list = []
        self._room_mesh: pyrender.Mesh | None = None
        self.uploads = 0  # instance assets loaded (cache misses)

    # -----------------------------------------------------------------------------------------
    def _add_node(self, mesh: pyrender.Mesh, pose: np.ndarray) -> pyrender.Node:
        node = self._scene.add(mesh, pose=pose)
        self._order[node] = len(self._order)
        self._nodes.append(node)
        return node

    def _sorted_mesh_nodes(self, scene: pyrender.Scene) -> list[pyrender.Node]:
        """Objects near to far, then the room (behind every object: its hidden pixels are never shaded)."""
        eye = scene.get_pose(scene.main_camera_node)[:3, 3]

        def key(n):
            return (n.mesh is self._room_mesh, float(np.linalg.norm(scene.get_pose(n)[:3, 3] - eye)),
                    self._order[n])

        return sorted(scene.mesh_nodes, key=key)

    def assets(self, meta) -> InstanceAssets:
        """The cached meshes of a library instance (loaded on first use)."""
        a = self._cache.get(meta.model_id)
        if a is None:
            if self.library is None:
                raise ValueError("this renderer has no mesh library")
            a = load_instance_assets(self.library, meta)
            self.uploads += 1
            self._cache[meta.model_id] = a
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(meta.model_id)
        return a

    def geometry(self, meta) -> ModelGeometry:
        return self.assets(meta).geometry

    def set_layout(self, layout: Layout, metas: dict) -> None:
        """Puts a layout's props and objects into the scene (no-op when it is already there).

        metas: model_id -> InstanceMeta for the layout's library instances.
        """
        key = (layout.split, layout.index, id(layout))
        if key == self._layout_key:
            return
        for n in self._nodes:
            self._scene.remove_node(n)
        self._order = {}
        self._nodes, self._colour_meshes, self._nocs_meshes = [], [], []
        self._room_mesh = None
        self._seg, self._obj_nodes = {}, {}
        self._room = []
        if layout.props:
            self._add_props(layout.props)
        if len(layout.objects) > MAX_INSTANCES:
            raise ValueError(f"at most {MAX_INSTANCES} objects per layout, got {len(layout.objects)}")
        coded: list[tuple[pyrender.Mesh, float]] = []
        for obj in layout.objects:
            coded += self._add_object(obj, metas)
        self._id_alphas = _material_alphas(coded) if len(layout.objects) <= MAX_CODED_INSTANCES else None
        self._layout_key = key

    def _add_props(self, props: tuple[Prop, ...]) -> None:
        """All props as one mesh in world coordinates, so that ``_set_view`` can order its
        primitives near to far for every viewpoint: early depth testing then shades each pixel of
        the room about once (pyrender itself draws nodes far to near)."""
        prims = []
        for prop in props:
            v, f, n, uv = primitive_mesh(prop.shape, prop.dims)
            R, t = prop.world_T_prop[:3, :3], prop.world_T_prop[:3, 3]
            vw = v @ R.T + t
            tex = uv / prop.material.texture_scale if prop.material.texture is not None else None
            prim = pyrender.Primitive(positions=vw.astype(np.float32), normals=(n @ R.T).astype(np.float32),
                                      indices=f, texcoord_0=None if tex is None else tex.astype(np.float32),
                                      material=_material(prop.material))
            prims.append(prim)
            self._room.append((vw.min(0), vw.max(0), prim))
        node = self._add_node(pyrender.Mesh(list(prims)), np.eye(4))
        self._seg[node] = PROP_SEG
        self._room_mesh = node.mesh

    def _add_object(self, obj: PlacedObject, metas: dict) -> list[tuple[pyrender.Mesh, float]]:
        """Adds an object's nodes; returns the meshes the merged pass draws for it, each with its alpha."""
        nodes, coded = [], []
        if obj.distractor is not None:
            d = obj.distractor
            node = self._add_node(primitive_pyrender_mesh(d.shape, d.dims, d.material), obj.world_T_obj)
            self._seg[node] = (obj.inst_id, 0, 0)
            nodes.append(node)
            coded.append((node.mesh, 2 * obj.inst_id / 255.0))
        else:
            a = self.assets(metas[obj.model_id])
            pose = obj.world_T_obj @ np.diag([obj.scale, obj.scale, obj.scale, 1.0])
            for group, mesh in a.colour:
                node = self._add_node(mesh, pose)
                self._seg[node] = (obj.inst_id, 1 if group == "handle" else 0, 0)
                self._colour_meshes.append(mesh)
                nodes.append(node)
            for group, mesh in a.nocs:
                self._add_node(mesh, pose)
                self._nocs_meshes.append(mesh)
                coded.append((mesh, (2 * obj.inst_id + (group == "handle")) / 255.0))
        self._obj_nodes[obj.inst_id] = nodes
        return coded

    # -----------------------------------------------------------------------------------------
    def _set_view(self, view: View) -> None:
        self._scene.set_pose(self._cam_node, view.world_T_cam @ GL_T_CV)
        for n in self._light_nodes:
            self._scene.remove_node(n)
        self._light_nodes = []
        self._scene.light_order.clear()
        for light in view.lights:
            if light.kind == "directional":
                pl = pyrender.DirectionalLight(color=light.colour, intensity=light.intensity)
                pose = _light_pose(light.direction)
            else:
                pl = pyrender.PointLight(color=light.colour, intensity=light.intensity)
                pose = np.eye(4)
                pose[:3, 3] = light.position
            node = self._scene.add(pl, pose=pose)
            self._scene.light_order[node] = len(self._light_nodes)
            self._light_nodes.append(node)
        self._scene.ambient_light = np.full(3, view.ambient)
        if self._room:
            eye = view.world_T_cam[:3, 3]
            # from the canonical order every time, so that ties never depend on the previous frame
            d = [(float(np.linalg.norm(eye - np.clip(eye, lo, hi))), k)
                 for k, (lo, hi, _) in enumerate(self._room)]
            self._room_mesh.primitives = [self._room[k][2] for _, k in sorted(d)]

    def _show(self, colour: bool, room: bool | None = None) -> None:
        """Colour meshes for the colour and ids passes, NOCS meshes for the NOCS passes; the props with the colour
        meshes unless ``room`` says otherwise (the merged pass draws them with the NOCS meshes)."""
        for m in self._colour_meshes:
            m.is_visible = colour
        for m in self._nocs_meshes:
            m.is_visible = not colour
        if self._room_mesh is not None:
            self._room_mesh.is_visible = colour if room is None else room

    def _pass(self, name: str, flags=pyrender.RenderFlags.NONE, seg=None, depth: bool = False):
        """One render call; multisampling off except for the colour pass; GL errors raise. Without ``depth`` the
        depth buffer is not read back (its conversion to metres costs as much as a flat pass's drawing): on
        framebuffer platforms (EGL) the colour half of pyrender's read, on OSMesa pyrender's render steps with
        the colour read alone."""
        single = self._single_sample and name != "colour" and not flags & pyrender.RenderFlags.SEG
        r, inner = self._r, self._r._renderer
        if not r._platform.supports_framebuffers():  # OSMesa
            out = self._pass_without_framebuffers(flags, seg, depth)
        else:
            if not depth:
                inner._read_main_framebuffer = lambda scene, flags: (_read_colour(inner, flags), None)
            try:
                with _single_sample() if single else contextlib.nullcontext():
                    out = r.render(self._scene, flags=flags, seg_node_map=seg)
            finally:
                inner.__dict__.pop("_read_main_framebuffer", None)  # pyrender's own method again
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise RuntimeError(f"OpenGL error {err:#x} in the {name} pass")
        return out

    def _pass_without_framebuffers(self, flags, seg, depth: bool):
        """``OffscreenRenderer.render`` where the platform has no framebuffers (OSMesa: pyrender draws into the
        context's own buffer, then reads its depth and colour back), the depth read only where asked for."""
        r, inner = self._r, self._r._renderer
        if (r._platform.viewport_width, r._platform.viewport_height) != (r.viewport_width, r.viewport_height):
            return r.render(self._scene, flags=flags, seg_node_map=seg)  # pyrender's resize path
        r._platform.make_current()
        try:
            inner.viewport_width, inner.viewport_height = r.viewport_width, r.viewport_height
            inner.point_size = r.point_size
            inner.render(self._scene, flags, seg)
            d = inner.read_depth_buf() if depth else None
            return (_read_front_rgba(inner) if flags & pyrender.RenderFlags.RGBA else inner.read_color_buf()), d
        finally:
            r._platform.make_uncurrent()

    def render(self, layout: Layout, view: View, metas: dict) -> RenderResult:
        """Renders one frame of ``layout`` seen from ``view``."""
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        self.set_layout(layout, metas)
        self._set_view(view)
        times["scene"] = time.perf_counter() - t0

        t = time.perf_counter()
        self._show(colour=True)
        color, _ = self._pass("colour")
        times["pass_colour"] = time.perf_counter() - t

        t = time.perf_counter()
        if self.merge_passes and self._id_alphas is not None:
            nocs, depth, inst, handle = self._ids_nocs_pass()
            times["pass_ids_nocs_depth"] = time.perf_counter() - t
        else:
            seg, depth = self._pass("ids", pyrender.RenderFlags.SEG, self._seg, depth=True)
            inst = seg[:, :, 0].copy()
            inst[inst == PROP_SEG[0]] = 0
            handle = (seg[:, :, 1] == 1) & (inst > 0)
            times["pass_ids_depth"] = time.perf_counter() - t

            t = time.perf_counter()
            # Props stay out of the NOCS pass: where the ids pass sees instance k, nothing is in front
            # of k's surface, and the nearest object surface (all objects are drawn) is k's.
            self._show(colour=False)
            nocs, _ = self._pass("nocs", pyrender.RenderFlags.FLAT)
            self._show(colour=True)
            times["pass_nocs"] = time.perf_counter() - t
        inst_mask = np.isin(inst, [o.inst_id for o in layout.instances])
        nocs = nocs * inst_mask[..., None].astype(np.uint8)

        t = time.perf_counter()
        px_all, bbox_all = self._silhouettes(layout, view, inst)
        times["pass_silhouettes"] = time.perf_counter() - t
        return RenderResult(np.ascontiguousarray(color), np.ascontiguousarray(depth, dtype=np.float32), inst,
                            handle, nocs, px_all, bbox_all, times)

    def _ids_nocs_pass(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pass 2 in one flat render: (NOCS (H, W, 3) uint8 before the instance mask, depth, ids, handle)."""
        for material, alpha in self._id_alphas:
            material.baseColorFactor = np.array([*material.baseColorFactor[:3], alpha], dtype=np.float32)
        self._show(colour=False, room=True)
        try:
            rgba, depth = self._pass("ids + nocs", pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA, depth=True)
        finally:
            self._show(colour=True)
            for material, _ in self._id_alphas:  # opaque again: the colour pass draws the distractors' materials
                material.baseColorFactor = np.array([*material.baseColorFactor[:3], 1.0], dtype=np.float32)
        code = rgba[:, :, 3]
        inst = np.where(code != PROP_SEG[0], code >> 1, 0).astype(np.uint8)
        handle = (code & 1).astype(bool) & (inst > 0)
        return rgba[:, :, :3], depth, inst, handle

    def _silhouettes(self, layout: Layout, view: View, inst: np.ndarray):
        """Unoccluded silhouette pixel counts and boxes of every object (BOP's px_count_all, bbox_obj)."""
        cam_T_world = np.linalg.inv(view.world_T_cam)
        boxes = {o.inst_id: projected_box(o, cam_T_world, self.intr) for o in layout.objects}
        px_all: dict[int, int] = {}
        bbox_all: dict[int, tuple[int, int, int, int]] = {}
        need = []
        for o in layout.objects:
            b = boxes[o.inst_id]
            if b is None:
                px_all[o.inst_id], bbox_all[o.inst_id] = 0, (-1, -1, -1, -1)
            elif any(k != o.inst_id and boxes[k] is not None and _boxes_overlap(b, boxes[k]) for k in boxes):
                need.append(o.inst_id)
            else:  # nothing can come in front of it: the visible pixels are the silhouette
                px_all[o.inst_id], bbox_all[o.inst_id] = _count_and_box(inst == o.inst_id)
        groups: list[list[int]] = []
        for k in need:  # greedy: each group holds objects with pairwise disjoint image boxes
            for g in groups:
                if not any(_boxes_overlap(boxes[k], boxes[j]) for j in g):
                    g.append(k)
                    break
            else:
                groups.append([k])
        for g in groups:
            seg_map = {n: (k, 0, 0) for k in g for n in self._obj_nodes[k]}
            seg, _ = self._pass("silhouette", pyrender.RenderFlags.SEG, seg_map)
            ids = seg[:, :, 0]
            for k in g:
                px_all[k], bbox_all[k] = _count_and_box(ids == k)
        return px_all, bbox_all

    def close(self) -> None:
        if self._r is not None:
            self._r.delete()
            self._r = None


class AloneRenderer:
    """Library instances rendered one at a time, each alone, into a frame widened by a margin: their amodal
    silhouettes, the part outside the frame included (BOP's ``mask`` and ``px_count_all``, ``bbox_obj``).

    The canvas is (H + 2 my) x (W + 2 mx) with the frame at offset (mx, my); double-sided parts draw both sides
    as in the frames (``load_instance_assets``), so a silhouette covers what the frame's renderer draws."""

    def __init__(self, intr: Intrinsics, library, znear: float = 0.05, zfar: float = 20.0):
        self.intr, self.library = intr, library
        self.mx, self.my = intr.width, intr.height  # a canvas three times the frame's size, as BOP's toolkit
        self._r = pyrender.OffscreenRenderer(intr.width + 2 * self.mx, intr.height + 2 * self.my)
        self._scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0])
        cam = pyrender.IntrinsicsCamera(intr.fx, intr.fy, intr.cx + self.mx + 0.5, intr.cy + self.my + 0.5,
                                        znear=znear, zfar=zfar)
        self._scene.add(cam, pose=GL_T_CV)  # the camera frame is the world
        self._cache: OrderedDict[str, InstanceAssets] = OrderedDict()
        self._single_sample = os.environ.get("PYOPENGL_PLATFORM") != "osmesa"

    def silhouette(self, meta, cam_T_obj: np.ndarray) -> np.ndarray:
        """(H + 2 my, W + 2 mx) bool: the instance ``meta`` at ``cam_T_obj`` = [sR | t] (NOCS units -> camera)."""
        cam_T_obj = np.asarray(cam_T_obj, dtype=np.float64)
        if cam_T_obj.shape != (4, 4):
            raise ValueError(f"cam_T_obj must be (4, 4), got {cam_T_obj.shape}")
        a = self._cache.get(meta.model_id)
        if a is None:
            a = self._cache[meta.model_id] = load_instance_assets(self.library, meta)
            while len(self._cache) > 96:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(meta.model_id)
        nodes = [self._scene.add(mesh, pose=cam_T_obj) for _, mesh in a.nocs]
        try:  # one sample a pixel, as the frames' passes (EGL would multisample the edges)
            with _single_sample() if self._single_sample else contextlib.nullcontext():
                depth = self._r.render(self._scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
        finally:
            for n in nodes:
                self._scene.remove_node(n)
        return np.asarray(depth) > 0

    def crop(self, large: np.ndarray) -> np.ndarray:
        """The frame's part of a silhouette."""
        return large[self.my:self.my + self.intr.height, self.mx:self.mx + self.intr.width]

    def close(self) -> None:
        if self._r is not None:
            self._r.delete()
            self._r = None


def _count_and_box(mask: np.ndarray) -> tuple[int, tuple[int, int, int, int]]:
    """Pixel count and BOP box (x, y, w, h) of a boolean mask; (-1, -1, -1, -1) when empty."""
    n = int(mask.sum())
    if n == 0:
        return 0, (-1, -1, -1, -1)
    rows = np.flatnonzero(mask.any(1))
    cols = np.flatnonzero(mask.any(0))
    return n, (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))

