"""Scene description and sampling, as plain data (dataclasses + numpy; no renderer here).

Frames. World: z up, metres; the support surface (table top or floor) is the plane z = 0 with
its placement rectangle centred at the origin. Camera: OpenCV (x right, y down, z forward,
metres); ``world_T_cam`` maps camera coordinates to the world. Objects: a library instance's
model frame is its NOCS frame (y up, tight box centred, diagonal 1) and ``world_T_obj`` is rigid,
so a model point p (NOCS units) lies at ``world_T_obj @ (scale * p)``; distractors use their
primitive frame (y up, metres) with scale 1. Ground truth follows as
``cam_T_obj = inv(world_T_cam) @ world_T_obj``: p_cam = s R p_nocs + t.

Purity. Every draw comes from a generator seeded by (seed, split, index, stream) only
(``frame_rng``): a layout by (seed, split, i // frames_per_layout), a viewpoint and its lights by
(seed, split, i). So a frame is a pure function of (config, seed, split, frame index), whichever
process renders it, in whatever order.

Placement. Objects rest on z = 0 in a stable pose with a random yaw: upright (model y up: mugs,
bowls, cameras, laptops on their base), or for bottles and cans sometimes lying on their side
when the hull's contact line carries the centre of mass. Footprints are the oriented rectangles
of the rotated convex hull; rejection sampling with a bounded number of tries per object keeps
them apart (``gap``), so objects never interpenetrate. An object that does not fit is skipped
and counted; a layout with fewer than ``min_objects`` placed is redrawn and counted; when every
redraw fails the config asks the impossible and ``UserError`` says which keys to change.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from common.errors import UserError
from datagen.backgrounds import R_UP, Prop, rigid, rot_z, sample_room
from datagen.categories import SPLITS
from datagen.distractors import CAN_LIE, DistractorSpec, primitive_mesh, sample_distractor

log = logging.getLogger(__name__)

STREAM_LAYOUT, STREAM_VIEW, STREAM_NOISE = 1, 2, 3
DISTRACTOR_SYNSET = "00000000"
# model y -> world x (horizontal), model x -> world z (up): a bottle or can on its side
R_SIDE = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
SPD_MAX_BOX = (600, 440)  # SPD drops a frame with a box wider / taller than this at 640 x 480
SPD_MIN_PIXELS = 64  # SPD drops an instance with fewer valid-depth pixels


def frame_rng(seed: int, split: str, index: int, stream: int) -> np.random.Generator:
    """The random stream ``stream`` of item ``index`` (a layout or a frame) of a split."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if index < 0 or seed < 0:
        raise ValueError(f"seed and index must be >= 0, got seed={seed}, index={index}")
    key = [int(seed), SPLITS.index(split), int(index), int(stream)]
    return np.random.default_rng(np.random.SeedSequence(key))


def layout_index(frame_index: int, frames_per_layout: int) -> int:
    return int(frame_index) // int(frames_per_layout)


def spd_box_limits(width: int, height: int) -> tuple[float, float]:
    """SPD's 600 x 440 box limit, scaled from 640 x 480 to the image size."""
    return SPD_MAX_BOX[0] * width / 640.0, SPD_MAX_BOX[1] * height / 480.0


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# ---------------------------------------------------------------------------------------------
# Plain data


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera, OpenCV convention: pixel (u, v) has its centre at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def from_config(cam) -> Intrinsics:
        return Intrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)

    @property
    def K(self) -> np.ndarray:  # (3, 3)
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height}

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of camera-frame points (N, 3) with z > 0."""
        p_cam = np.asarray(p_cam, dtype=np.float64)
        if p_cam.ndim != 2 or p_cam.shape[1] != 3:
            raise ValueError(f"p_cam must be (N, 3), got {p_cam.shape}")
        z = p_cam[:, 2]
        return np.stack([self.fx * p_cam[:, 0] / z + self.cx, self.fy * p_cam[:, 1] / z + self.cy], 1)


@dataclass(frozen=True, eq=False)
class ModelGeometry:
    """What placement needs of a model, in model units (NOCS for instances, metres for primitives)."""

    hull: np.ndarray  # (K, 3) convex-hull vertices
    centroid: np.ndarray  # (3,) volume centroid of the hull (stands in for the centre of mass)

    @staticmethod
    def from_vertices(vertices: np.ndarray) -> ModelGeometry:
        """Convex hull and its volume centroid from any vertex set (V, 3), V >= 4."""
        from scipy.spatial import ConvexHull

        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise ValueError(f"vertices must be (V, 3) with V >= 4, got {v.shape}")
        hull = ConvexHull(v)
        pts = v[np.sort(hull.vertices)]
        tris = v[hull.simplices]  # (F, 3, 3) faces; volume centroid from tetrahedra with an inner point
        o = pts.mean(0)
        vol = np.abs(np.einsum("ij,ij->i", tris[:, 0] - o, np.cross(tris[:, 1] - o, tris[:, 2] - o))) / 6
        cent = (vol[:, None] * (tris.sum(1) + o) / 4).sum(0) / max(vol.sum(), 1e-18)
        return ModelGeometry(pts, cent)


@dataclass(frozen=True, eq=False)
class PlacedObject:
    """One object of a layout: a library instance (class 1..K of the set) or a distractor (class 0)."""

    inst_id: int  # 1-based id in the mask and _meta.txt
    class_id: int
    synset: str
    model_id: str
    category: str  # library category, or "distractor"
    scale: float  # metres per model unit (NOCS -> metres; 1 for distractors)
    world_T_obj: np.ndarray  # (4, 4) rigid
    extent: np.ndarray  # (3,) tight-box size in model units
    rest: str  # "upright" or "side"
    footprint: np.ndarray  # (4, 2) world xy corners of the footprint rectangle
    distractor: DistractorSpec | None = None


@dataclass(frozen=True, eq=False)
class Layout:
    """The static part of a scene folder: support, room, objects (and a background image)."""

    split: str
    index: int  # layout index: frame index // frames_per_layout
    support: str  # "table", "floor", or "plane" (invisible, images mode)
    support_size: tuple[float, float]  # metres
    props: tuple[Prop, ...]
    objects: tuple[PlacedObject, ...]
    background: int | None  # index into the sorted background images (images mode)
    retries: int  # layouts redrawn because fewer than min_objects fitted
    skipped: int  # objects of the final layout that did not fit

    @property
    def instances(self) -> tuple[PlacedObject, ...]:
        return tuple(o for o in self.objects if o.class_id > 0)


@dataclass(frozen=True, eq=False)
class Light:
    kind: str  # "point" or "directional"
    colour: tuple[float, float, float]
    intensity: float
    position: np.ndarray  # (3,) world; for a directional light a point on its ray (unused)
    direction: np.ndarray  # (3,) world unit vector the light travels along (directional only)


@dataclass(frozen=True, eq=False)
class View:
    world_T_cam: np.ndarray  # (4, 4) OpenCV camera
    lights: tuple[Light, ...]
    ambient: float
    retries: int  # viewpoints resampled because a box broke SPD's size rule
    spd_boxes_ok: bool  # whether the final viewpoint passed the projected-box check


# ---------------------------------------------------------------------------------------------
# Geometry helpers


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """world_T_cam (4, 4) of an OpenCV camera at ``eye`` looking at ``target``, rolled by ``roll`` rad."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    if eye.shape != (3,) or target.shape != (3,):
        raise ValueError(f"eye and target must be (3,), got {eye.shape} and {target.shape}")
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    return rigid(np.stack([x, y, z], 1), eye)


def extent_corners(extent: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of a box of size ``extent`` (3,) centred at the origin."""
    if np.shape(extent) != (3,):
        raise ValueError(f"extent must be (3,), got {np.shape(extent)}")
    e = np.asarray(extent, dtype=np.float64) / 2
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return signs * e


def projected_box(obj: PlacedObject, cam_T_world: np.ndarray, intr: Intrinsics) -> np.ndarray | None:
    """The pixel box [x1, y1, x2, y2) that holds every pixel the object can cover, clipped to the image;
    None when it is out of view.

    Conservative: the object lies inside its 3D box, whose image is the hull of its projected
    corners; a pixel is covered when its centre (integer coordinates) is. A box with corners behind
    the camera projects onto the whole image.
    """
    pts = extent_corners(obj.extent) * obj.scale
    cam = (cam_T_world @ obj.world_T_obj)[:3]
    p = pts @ cam[:, :3].T + cam[:, 3]
    if np.all(p[:, 2] <= 1e-3):
        return None
    if np.any(p[:, 2] <= 1e-3):
        return np.array([0.0, 0.0, intr.width, intr.height])
    uv = intr.project(p)
    lo = np.clip(np.floor(uv.min(0)), 0, [intr.width, intr.height])
    hi = np.clip(np.floor(uv.max(0)) + 1, 0, [intr.width, intr.height])
    if np.any(hi <= lo):
        return None
    return np.concatenate([lo, hi])


def is_stable(points: np.ndarray, centroid: np.ndarray, tol: float) -> bool:
    """Whether a rigid body with hull ``points`` (N, 3) resting on z = min z carries ``centroid``.

    The support polygon is the convex hull of the points within ``tol`` of the lowest; the body
    is stable when the centroid projects inside it (within ``tol``; a line contact counts, as a
    cylinder on its side rests on a line).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    contact = points[points[:, 2] <= points[:, 2].min() + tol, :2]
    c = np.asarray(centroid, dtype=np.float64)[:2]
    if len(contact) >= 3:
        from scipy.spatial import ConvexHull, QhullError

        try:
            hull = ConvexHull(contact)
            # hull.equations: n . x + d <= 0 inside
            return bool(np.all(hull.equations[:, :2] @ c + hull.equations[:, 2] <= tol))
        except QhullError:
            pass  # collinear contact points: a line
    if len(contact) == 1:
        return bool(np.linalg.norm(contact[0] - c) <= tol)
    # distance from c to the segment spanned by the (collinear) contact points
    d = contact - contact.mean(0)
    axis = np.linalg.svd(d, full_matrices=False)[2][0]
    s = d @ axis
    a, b = contact.mean(0) + s.min() * axis, contact.mean(0) + s.max() * axis
    ab = b - a
    t = np.clip(np.dot(c - a, ab) / max(np.dot(ab, ab), 1e-18), 0, 1)
    return bool(np.linalg.norm(a + t * ab - c) <= tol)


def _obb_overlap(c1, axes1, h1, c2, axes2, h2) -> bool:
    """Separating-axis test of two oriented rectangles (centre (2,), axes (2, 2) columns, half sizes (2,))."""
    d = c2 - c1
    for axes in (axes1, axes2):
        for k in range(2):
            a = axes[:, k]
            r1 = h1[0] * abs(a @ axes1[:, 0]) + h1[1] * abs(a @ axes1[:, 1])
            r2 = h2[0] * abs(a @ axes2[:, 0]) + h2[1] * abs(a @ axes2[:, 1])
            if abs(a @ d) > r1 + r2:
                return False
    return True


# ---------------------------------------------------------------------------------------------
# Layout sampling


@dataclass
class _Item:
    kind: str  # "instance" or "distractor"
    meta: object  # InstanceMeta or DistractorSpec
    geometry: ModelGeometry
    scale: float
    R_rest: np.ndarray = None
    rest: str = "upright"
    lo: np.ndarray = None  # (2,) footprint rectangle in the rest frame (before yaw), metres
    hi: np.ndarray = None
    z_lift: float = 0.0


def _rest_pose(item: _Item, rng: np.random.Generator, lying_probability: float, lying: frozenset[str]) -> None:
    lie = False
    if item.kind == "instance":
        lie = item.meta.category in lying and rng.random() < lying_probability
    else:
        lie = item.meta.shape in CAN_LIE and rng.random() < 0.5
    R_up = R_UP
    if lie:
        R = R_SIDE @ rot_y(float(rng.uniform(0, 2 * np.pi)))
        pts = item.geometry.hull @ R.T * item.scale
        tol = max(0.002, 0.01 * float(np.ptp(pts, axis=0).max()))
        if is_stable(pts, R @ item.geometry.centroid * item.scale, tol):
            item.R_rest, item.rest = R, "side"
        else:
            log.info("%s is not stable on its side; placed upright",
                     getattr(item.meta, "model_id", item.kind))
            item.R_rest = R_up
    else:
        item.R_rest = R_up
    pts = item.geometry.hull @ item.R_rest.T * item.scale
    item.lo, item.hi = pts[:, :2].min(0), pts[:, :2].max(0)
    item.z_lift = -float(pts[:, 2].min())


def _choose_instances(rng: np.random.Generator, pool: Sequence, n: int, names: Sequence[str]) -> list:
    """n instances: a category of ``names`` uniformly among those present, then an unused instance of it when
    possible."""
    by_cat = {c: [m for m in pool if m.category == c] for c in names}
    cats = [c for c in names if by_cat[c]]
    used: set[str] = set()
    out = []
    for _ in range(n):
        cat = cats[int(rng.integers(len(cats)))]
        fresh = [m for m in by_cat[cat] if m.model_id not in used] or by_cat[cat]
        m = fresh[int(rng.integers(len(fresh)))]
        used.add(m.model_id)
        out.append(m)
    return out


def _place(items: list[_Item], rng: np.random.Generator, size: tuple[float, float], gap: float,
           tries: int) -> list[tuple[_Item, np.ndarray, np.ndarray]]:
    """Rejection sampling of (yaw, position) per item; returns (item, world_T_obj, footprint (4, 2))."""
    sx, sy = size
    placed: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (centre, axes, half) inflated
    out = []
    for item in items:
        half = (item.hi - item.lo) / 2
        off = (item.hi + item.lo) / 2
        for _ in range(tries):
            yaw = float(rng.uniform(0, 2 * np.pi))
            p = rng.uniform([-sx / 2, -sy / 2], [sx / 2, sy / 2])
            axes = rot_z(yaw)[:2, :2]
            centre = p + axes @ off
            corners = centre + (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half) @ axes.T
            if np.any(np.abs(corners) > [sx / 2, sy / 2]):
                continue
            hinf = half + gap / 2
            if any(_obb_overlap(centre, axes, hinf, c, a, h) for c, a, h in placed):
                continue
            placed.append((centre, axes, hinf))
            world_T_obj = rigid(rot_z(yaw) @ item.R_rest, (p[0], p[1], item.z_lift))
            out.append((item, world_T_obj, corners))
            break
    return out


def sample_layout(cfg, split: str, index: int, pool: Sequence, geometry: Callable[[object], ModelGeometry],
                  n_backgrounds: int | None = None) -> Layout:
    """Layout ``index`` of ``split``: a pure function of (cfg.seed, split, index, the pool).

    cfg: a DatasetConfig. pool: the InstanceMeta objects frames of this split draw from (in the
    library's order). geometry: the ModelGeometry (NOCS units) of an InstanceMeta.
    n_backgrounds: the number of background images (images mode).
    """
    if not pool:
        raise ValueError("pool must hold at least one instance")
    sc = cfg.scene
    images = cfg.background.mode == "images"
    if images and not n_backgrounds:
        raise ValueError("n_backgrounds must be > 0 in images mode")
    cats = cfg.category_set
    lying = frozenset(c.name for c in cats if c.can_lie)
    rng = frame_rng(cfg.seed, split, index, STREAM_LAYOUT)
    support = sc.support if sc.support != "random" else ("table", "floor")[int(rng.integers(2))]
    size = (float(rng.uniform(*sc.support_size)), float(rng.uniform(*sc.support_size)))
    retries = 0
    for _attempt in range(sc.layout_retries + 1):
        n = int(rng.integers(sc.min_objects, sc.max_objects + 1))
        m = int(rng.integers(sc.min_distractors, sc.max_distractors + 1))
        items = [_Item("instance", meta, geometry(meta), float(meta.scale))
                 for meta in _choose_instances(rng, pool, n, cats.names)]
        for _ in range(m):
            spec = sample_distractor(rng)
            verts = primitive_mesh(spec.shape, spec.dims, segments=16)[0]
            items.append(_Item("distractor", spec, ModelGeometry.from_vertices(verts), 1.0))
        for it in items:
            _rest_pose(it, rng, sc.lying_probability, lying)
        # big footprints first: they are the hard ones to fit (stable sort keeps the draw order otherwise)
        order = sorted(range(len(items)), key=lambda k: -float(np.prod(items[k].hi - items[k].lo)))
        placed = _place([items[k] for k in order], rng, size, sc.gap, sc.placement_tries)
        n_inst = sum(1 for it, _, _ in placed if it.kind == "instance")
        if n_inst >= sc.min_objects:
            break
        retries += 1
        log.warning("%s layout %d: %d of %d objects fit on the %.2f x %.2f m support; redrawing (retry %d)",
                    split, index, n_inst, n, size[0], size[1], retries)
    else:
        raise UserError(f"cannot place {sc.min_objects} objects on a {size[0]:.2f} x {size[1]:.2f} m support "
                        f"({split} layout {index}, {sc.layout_retries + 1} layouts tried): lower "
                        f"data.scene.min_objects or raise data.scene.support_size")
    skipped = len(items) - len(placed)
    # ids: instances in placement order, then distractors
    placed.sort(key=lambda x: x[0].kind != "instance")
    objects = []
    for k, (it, world_T_obj, corners) in enumerate(placed):
        if it.kind == "instance":
            meta = it.meta
            objects.append(PlacedObject(k + 1, cats.class_id(meta.category), str(meta.synset), str(meta.model_id),
                                        str(meta.category), float(meta.scale), world_T_obj,
                                        np.asarray(meta.extent, dtype=np.float64), it.rest, corners))
        else:
            spec = it.meta
            ext = np.ptp(it.geometry.hull, axis=0)
            objects.append(PlacedObject(k + 1, 0, DISTRACTOR_SYNSET, f"distractor_{spec.shape}", "distractor",
                                        1.0, world_T_obj, ext, it.rest, corners, spec))
    if images:
        props: list[Prop] = []
        background = int(rng.integers(n_backgrounds))
        support = "plane"
    else:
        reach = cfg.camera.distance[1] + 3 * cfg.camera.lookat_jitter + 0.5 * float(np.hypot(*size))
        props = sample_room(rng, support, size, sc.room_size, sc.clutter, reach, sc.textured_probability)
        background = None
    return Layout(split, int(index), support, size, tuple(props), tuple(objects), background, retries,
                  skipped)


# ---------------------------------------------------------------------------------------------
# Viewpoints and lights


def _boxes_ok(layout: Layout, world_T_cam: np.ndarray, intr: Intrinsics) -> bool:
    cam_T_world = np.linalg.inv(world_T_cam)
    max_w, max_h = spd_box_limits(intr.width, intr.height)
    for obj in layout.instances:
        box = projected_box(obj, cam_T_world, intr)
        if box is not None and (box[2] - box[0] > max_w or box[3] - box[1] > max_h):
            return False
    return True


def sample_view(cfg, layout: Layout, frame_index: int, intr: Intrinsics) -> View:
    """Viewpoint, lights and ambient of one frame: a pure function of (cfg.seed, split, frame_index).

    The camera looks at the objects' centre (jittered) from a distance, azimuth and elevation
    drawn like a hand-held table-top capture; a viewpoint whose projected object boxes break
    SPD's size rule is redrawn up to ``camera.view_retries`` times.
    """
    cam, lc = cfg.camera, cfg.lights
    rng = frame_rng(cfg.seed, layout.split, frame_index, STREAM_VIEW)
    objs = layout.instances or layout.objects
    centres = np.array([o.world_T_obj[:3, 3] for o in objs])
    centre = centres.mean(0) if len(centres) else np.zeros(3)
    retries, ok = 0, False
    for attempt in range(cam.view_retries + 1):
        target = centre + np.concatenate([rng.normal(0, cam.lookat_jitter, 2), [0.0]])
        az = rng.uniform(0, 2 * np.pi)
        el = np.radians(rng.uniform(*cam.elevation_deg))
        d = rng.uniform(*cam.distance)
        roll = np.radians(rng.uniform(-cam.roll_deg, cam.roll_deg))
        eye = target + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        world_T_cam = look_at(eye, target, roll)
        if _boxes_ok(layout, world_T_cam, intr):
            ok = True
            break
        if attempt < cam.view_retries:
            retries += 1
    lights = []
    for _ in range(int(rng.integers(lc.count[0], lc.count[1] + 1))):
        colour = 1.0 + lc.colour_jitter * rng.uniform(-1, 1, 3)
        colour = tuple(float(c) for c in colour / colour.max())
        if rng.random() < lc.directional_probability:
            a, e = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(30, 85))
            direction = -np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            lights.append(Light("directional", colour, float(rng.uniform(*lc.directional_intensity)),
                                -2.0 * direction, direction))
        else:
            pos = np.array([*rng.uniform(-1.5, 1.5, 2), rng.uniform(*lc.height)])
            lights.append(Light("point", colour, float(rng.uniform(*lc.intensity)), pos,
                                np.array([0.0, 0.0, -1.0])))
    ambient = float(rng.uniform(*lc.ambient))
    return View(world_T_cam, tuple(lights), ambient, retries, ok)


def cam_T_obj(view: View, obj: PlacedObject) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R (3, 3), t (3,)) with p_cam = s R p_model + t."""
    T = np.linalg.inv(view.world_T_cam) @ obj.world_T_obj
    return obj.scale, T[:3, :3], T[:3, 3]
