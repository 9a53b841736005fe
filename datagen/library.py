"""The mesh library on disk: procedural instances written, listed and read back.

Layout under a library root::

    models/<split>/<category>/<model_id>/model.glb    parts with PBR materials and textures
                                        /points.npy   (1024, 3) float32 surface points, NOCS frame
                                        /meta.json    InstanceMeta (written last: marks completion)
    obj_models/<split>.pkl                           {model_id: (1024, 3) points}, SPD's format
    obj_models/mug_meta.pkl                          {model_id: [T0 (3,), s0]}, SPD's mug frame

Conventions. Mesh vertices are in the NOCS canonical frame: y up, tight bounding box centred at
the origin, box diagonal 1, mug handle on +x. ``meta.scale`` is the metric box diagonal in
metres (NOCS unit -> metres). For mugs, SPD's mug frame re-centres the origin on the body axis:
``p_mug = s0 (p_nocs + T0)``; ``obj_models/*.pkl`` hold mug points in that frame (as SPD's
``camera_*.pkl`` do), while ``points.npy`` and the meshes stay in the plain NOCS frame.

An instance is a pure function of (category, split, index, seed): its random stream is seeded
by exactly those four values, so the same arguments give byte-identical files and the splits
draw disjoint instances.
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from common.errors import UserError
from common.fileio import atomic_dir, atomic_pickle, ensure_dir
from datagen.categories import CLASS_IDS, NOCS, SPLITS, Category, CategorySet, check_category, check_split
from datagen.shapes.base import Part, Shape, normalise

LIBRARY_VERSION = "2"


def _code_hash() -> str:
    """A hash of the code every category's instances pass through (parts, materials, normalisation, points)."""
    import hashlib

    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in (here / "shapes" / "base.py", here / "materials.py", here / "library.py"):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


GENERATOR = _code_hash()


def category_hash(cat: Category) -> str:
    """The hash of the code and files that make one category's instances (``InstanceMeta.generator``): the
    shared code (GENERATOR) and the category's generator module, or its mesh files (a mesh folder's bytes,
    a ShapeNetCore synset's names, sizes and times), their reader and its keys. An instance written by other
    code or from other files is made again; a new category leaves the others' instances as they are."""
    return _category_hash(cat, GENERATOR)


@functools.lru_cache(maxsize=64)
def _category_hash(cat: Category, code: str) -> str:
    import hashlib
    import importlib.util

    h = hashlib.sha256(code.encode())
    if cat.generator:
        try:
            spec = importlib.util.find_spec(cat.generator)
        except (ImportError, ValueError):
            spec = None
        if spec is None or not spec.origin:
            raise UserError(f"category '{cat.name}': generator module {cat.generator} not found")
        h.update(Path(spec.origin).read_bytes())
    elif cat.from_meshes:
        for module in ("user_meshes.py", "mesh_import.py", "shapenet.py"):
            h.update(Path(__file__).with_name(module).read_bytes())
        h.update(repr((cat.max_faces, cat.up, cat.front, cat.materials)).encode())
        if cat.meshes:
            from datagen.user_meshes import mesh_files

            folder = Path(cat.meshes)
            for f in [folder / "category.yaml", *mesh_files(folder)]:
                h.update(f.name.encode() + b"\0" + f.read_bytes())
        else:  # a read-only copy of thousands of models: their names, sizes and times, not their bytes
            from datagen.shapenet import model_files

            for mid, f in model_files(cat.shapenet, cat.synset_id).items():
                st = f.stat()
                h.update(f"{mid}/{f.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    else:
        raise no_source(cat)
    return h.hexdigest()[:16]


def no_source(cat: Category) -> UserError:
    """The one line of making instances of a category without a source (a described one)."""
    return UserError(f"category '{cat.name}' has no source of instances (generator:, meshes: or shapenet:); a "
                     f"described category serves frames and checkpoints made elsewhere")
N_SURFACE_SAMPLES = 3072  # SPD: area-weighted samples before farthest-point sampling
N_MODEL_POINTS = 1024


@dataclass(frozen=True)
class InstanceMeta:
    """What a later stage needs to know of one instance without loading its mesh."""

    model_id: str
    category: str
    class_id: int
    synset: str
    split: str
    index: int
    seed: int
    style: str
    scale: float  # metres per NOCS unit (metric diagonal of the tight box)
    extent: tuple[float, float, float]  # tight-box size in NOCS units
    mug_T0: tuple[float, float, float] | None
    mug_s0: float | None
    params: dict
    version: str = LIBRARY_VERSION
    generator: str = ""  # category_hash of the code (and files) that wrote it
    source: str = "generator"  # Category.source's kind: 'generator', 'mesh folder' or 'ShapeNetCore'

    @staticmethod
    def from_json(data: dict) -> InstanceMeta:
        data = dict(data)
        data["extent"] = tuple(data["extent"])
        if "source" not in data:  # written before instances recorded their source
            data["source"] = "mesh folder" if "source" in data.get("params", {}) else "generator"
        if data.get("mug_T0") is not None:
            data["mug_T0"] = tuple(data["mug_T0"])
        return InstanceMeta(**data)


def model_id(category: str, split: str, index: int, seed: int) -> str:
    return f"{category}_{split}_s{seed}_{index:04d}"


def instance_rng(category: Category, split: str, index: int, seed: int) -> np.random.Generator:
    """The random stream of one instance: seeded by (seed, category, split, index) only."""
    key = [int(seed), category.seed_key, SPLITS.index(split), int(index)]
    return np.random.default_rng(np.random.SeedSequence(key))


# ---------------------------------------------------------------------------------------------
# Point sampling (SPD's recipe)


def sample_surface(parts: list[Part], n: int, rng: np.random.Generator) -> np.ndarray:
    """Area-weighted uniform samples on the union of the parts' triangles. (n, 3)."""
    tris = np.concatenate([p.vertices[p.faces] for p in parts])  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    face = rng.choice(len(tris), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    t = tris[face]
    return a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]


def farthest_point_sampling(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Indices of ``k`` points chosen greedily, each the farthest from those already chosen."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    if k > len(points):
        raise ValueError(f"cannot pick {k} of {len(points)} points")
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = start
    dist = np.sum((points - points[start]) ** 2, axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.sum((points - points[chosen[i]]) ** 2, axis=1))
    return chosen


def model_points(parts: list[Part], rng: np.random.Generator) -> np.ndarray:
    """SPD's model point set: 3072 area-weighted samples, then FPS down to 1024. (1024, 3)."""
    dense = sample_surface(parts, N_SURFACE_SAMPLES, rng)
    return dense[farthest_point_sampling(dense, N_MODEL_POINTS)]


def mug_frame(points: np.ndarray, body_axis_x: float) -> tuple[np.ndarray, float]:
    """SPD's mug frame: shift the body axis onto the origin, rescale the symmetric box to diagonal 1.

    Returns (T0, s0) with p_mug = s0 (p + T0).
    """
    T0 = np.array([-body_axis_x, 0.0, 0.0])
    size = 2 * np.abs(points + T0).max(axis=0)
    return T0, float(1.0 / np.linalg.norm(size))


# ---------------------------------------------------------------------------------------------
# Generation


@dataclass
class Instance:
    meta: InstanceMeta
    shape: Shape  # normalised: NOCS frame
    points: np.ndarray  # (1024, 3) NOCS frame


def generate_instance(category: str, split: str, index: int, seed: int = 0,
                      categories: CategorySet = NOCS) -> Instance:
    """Draws one instance of a category of ``categories``: a pure function of its arguments (and, for a
    mesh folder, of its files)."""
    check_category(category, categories)
    check_split(split)
    cat = categories[category]
    rng = instance_rng(cat, split, index, seed)
    raw = _raw_shape(cat, split, index, rng)
    shape, _, factor = normalise(raw)
    pts = model_points(shape.parts, rng)
    lo = np.concatenate([p.vertices for p in shape.parts]).min(0)
    hi = np.concatenate([p.vertices for p in shape.parts]).max(0)
    T0 = s0 = None
    if category == "mug":
        T0_arr, s0 = mug_frame(np.concatenate([p.vertices for p in shape.parts]), shape.body_axis_x)
        T0 = tuple(float(x) for x in T0_arr)
    meta = InstanceMeta(
        model_id=model_id(category, split, index, seed), category=category, class_id=CLASS_IDS.get(category, 0),
        synset=cat.synset_id, split=split, index=int(index), seed=int(seed), style=shape.style,
        scale=float(round(1.0 / factor, 6)), extent=tuple(float(x) for x in (hi - lo)),
        mug_T0=T0, mug_s0=s0, params=_plain(shape.params), generator=category_hash(cat), source=source_kind(cat))
    return Instance(meta, shape, pts.astype(np.float32))


def source_kind(cat: Category) -> str:
    """What ``InstanceMeta.source`` records of a category's source."""
    return "generator" if cat.generator else cat.source


def check_one_source(root: str | Path, categories: CategorySet) -> None:
    """A library keeps one source's instances of a name: instances of a category's name made from another
    source (procedural, a mesh folder, ShapeNetCore) are one line naming the library, before anything is
    written. Only the first instance of each split is read."""
    for cat in categories:
        want = source_kind(cat)
        for split in SPLITS:
            d = Path(root) / "models" / split / cat.name
            first = next((p for p in sorted(d.iterdir()) if (p / "meta.json").is_file()), None) if d.is_dir() else None
            if first is None:
                continue
            have = MeshLibrary.meta(first).source
            if have != want:
                raise UserError(f"mesh library {root} holds '{cat.name}' instances made by {have}; instances made by "
                                f"{want} go into another library (data.meshes / --out), so that the two never mix")


@functools.lru_cache(maxsize=32)  # a synset of hundreds of models is listed once, not once an instance
def category_files(cat: Category) -> dict[str, list[Path]]:
    """{split: mesh files} of a category from meshes (a mesh folder or a ShapeNetCore synset)."""
    from datagen.user_meshes import split_files, split_named

    if cat.shapenet:
        from datagen.shapenet import model_files

        return split_named(model_files(cat.shapenet, cat.synset_id), f"category '{cat.name}'",
                           f"a model of {Path(cat.shapenet) / cat.synset_id}", cat.val, cat.test, cat.train,
                           cat.val_fraction, cat.split_seed)
    return split_files(cat.meshes, cat.val, cat.test, cat.val_fraction, cat.split_seed)


def mesh_file_shape(cat: Category, path: Path, rng: np.random.Generator) -> Shape:
    """One mesh file of a category from meshes as its raw Shape (metres, NOCS axes)."""
    from datagen.user_meshes import load_user_mesh

    up, front = cat.up, cat.front
    if cat.shapenet:
        from datagen.shapenet import axes

        up, front = axes(cat.synset_id, path)
    return load_user_mesh(path, cat.name, up, front, cat.size, cat.materials, rng, cat.max_faces)


def _raw_shape(cat: Category, split: str, index: int, rng: np.random.Generator) -> Shape:
    if cat.from_meshes:
        files = category_files(cat)[split]
        if index >= len(files):
            raise UserError(f"category '{cat.name}': {cat.meshes or cat.shapenet} has {len(files)} {split} meshes, "
                            f"instance {index} asked for")
        return mesh_file_shape(cat, files[index], rng)
    if not cat.generator:
        raise no_source(cat)
    import importlib

    try:
        module = importlib.import_module(cat.generator)
    except ImportError as e:
        raise UserError(f"category '{cat.name}': generator module {cat.generator} does not import ({e})") from None
    if not callable(getattr(module, "generate", None)):
        raise UserError(f"category '{cat.name}': {cat.generator} has no generate(rng) -> Shape")
    shape = module.generate(rng)
    if not isinstance(shape, Shape) or not shape.parts:
        raise UserError(f"category '{cat.name}': {cat.generator}.generate returned no Shape with parts")
    return shape


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return round(float(v), 6)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def shape_to_scene(shape: Shape) -> trimesh.Scene:
    """The parts as a trimesh scene with PBR materials (what model.glb holds)."""
    from trimesh.visual import TextureVisuals
    from trimesh.visual.material import PBRMaterial

    scene = trimesh.Scene()
    for part in shape.parts:
        m = part.material
        color = [int(round(255 * c)) for c in m.base_color] + [255]
        kwargs = dict(baseColorFactor=color, metallicFactor=float(m.metallic), roughnessFactor=float(m.roughness),
                      name=part.name)
        if m.texture is not None:
            kwargs["baseColorTexture"] = Image.fromarray(m.texture)
            kwargs["baseColorFactor"] = [255, 255, 255, 255]
        if part.double_sided:  # glTF's flag: the renderer draws the part from both sides
            kwargs["doubleSided"] = True
        mesh = trimesh.Trimesh(part.vertices, part.faces, process=False)
        mesh.visual = TextureVisuals(uv=part.uv if m.texture is not None else None, material=PBRMaterial(**kwargs))
        if part.colors is not None:  # glTF's COLOR_0
            mesh.visual.vertex_attributes["color"] = np.asarray(part.colors, np.uint8)
        scene.add_geometry(mesh, geom_name=part.name, node_name=part.name)
    return scene


def write_instance(root: str | Path, inst: Instance) -> Path:
    """Writes one instance folder atomically (temporary folder, then rename)."""
    meta = inst.meta
    final = Path(root) / "models" / meta.split / meta.category / meta.model_id
    ensure_dir(final.parent)
    with atomic_dir(final) as tmp:  # an incomplete folder from an interrupted run is replaced
        (tmp / "model.glb").write_bytes(shape_to_scene(inst.shape).export(file_type="glb"))
        np.save(tmp / "points.npy", inst.points)
        (tmp / "meta.json").write_text(json.dumps(asdict(meta), indent=1, sort_keys=True) + "\n")
    return final


def is_complete(root: str | Path, category: str, split: str, index: int, seed: int,
                categories: CategorySet = NOCS) -> bool:
    """Whether the instance is on disk, whole, and written by this generator code (and mesh files)."""
    d = Path(root) / "models" / split / category / model_id(category, split, index, seed)
    if not all((d / f).is_file() for f in ("model.glb", "points.npy", "meta.json")):
        return False
    try:
        return json.loads((d / "meta.json").read_text()).get("generator") == category_hash(categories[category])
    except ValueError:
        return False


# ---------------------------------------------------------------------------------------------
# Reading


class MeshLibrary:
    """Read access to a library root written by ``datagen meshes``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not (self.root / "models").is_dir():
            raise UserError(f"no mesh library at {self.root} (make one with: datagen meshes --out {self.root} ...)")

    def instances(self, split: str, category: str | None = None, categories: CategorySet = NOCS
                  ) -> list[InstanceMeta]:
        """Complete instances of a split (and category) of ``categories``, sorted by their order then index."""
        check_split(split)
        cats = categories.names if category is None else (check_category(category, categories),)
        out = []
        for cat in cats:
            d = self.root / "models" / split / cat
            if not d.is_dir():
                continue
            for sub in sorted(d.iterdir()):
                if sub.name.startswith(".") or not (sub / "meta.json").is_file():
                    continue
                out.append(self.meta(sub))
        out.sort(key=lambda m: (cats.index(m.category), m.seed, m.index))
        return out

    def all_instances(self, split: str) -> list[InstanceMeta]:
        """Complete instances of a split of every category on disk: the NOCS six in their order, then the
        others by name."""
        d = self.root / "models" / check_split(split)
        names = sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []
        order = [n for n in NOCS.names if n in names] + [n for n in names if n not in NOCS.names]
        out = []
        for cat in order:
            for sub in sorted((d / cat).iterdir()):
                if not sub.name.startswith(".") and (sub / "meta.json").is_file():
                    out.append(self.meta(sub))
        out.sort(key=lambda m: (order.index(m.category), m.seed, m.index))
        return out

    def folder(self, meta: InstanceMeta) -> Path:
        return self.root / "models" / meta.split / meta.category / meta.model_id

    @staticmethod
    def meta(folder: Path) -> InstanceMeta:
        try:
            return InstanceMeta.from_json(json.loads((folder / "meta.json").read_text()))
        except (ValueError, TypeError, KeyError) as e:
            raise UserError(f"instance metadata does not parse: {folder / 'meta.json'} ({e})") from None

    def load_scene(self, meta: InstanceMeta) -> trimesh.Scene:
        """The instance's parts (NOCS frame) with their materials."""
        path = self.folder(meta) / "model.glb"
        try:
            scene = trimesh.load(path, file_type="glb", force="scene", process=False)
        except Exception as e:  # trimesh raises many types for a corrupt file
            raise UserError(f"mesh file does not parse: {path} ({type(e).__name__}: {e})") from None
        if not scene.geometry:
            raise UserError(f"mesh file has no geometry: {path}")
        return scene

    def points(self, meta: InstanceMeta) -> np.ndarray:
        """(1024, 3) float32 surface points in the NOCS frame (not the mug frame)."""
        return np.load(self.folder(meta) / "points.npy")


def write_obj_models(root: str | Path, split: str) -> Path:
    """Rebuilds obj_models/<split>.pkl and obj_models/mug_meta.pkl from the instances on disk."""
    lib = MeshLibrary(root)
    models = {}
    for meta in lib.all_instances(split):
        pts = lib.points(meta).astype(np.float32)
        if meta.category == "mug":
            pts = (meta.mug_s0 * (pts + np.asarray(meta.mug_T0))).astype(np.float32)
        models[meta.model_id] = pts
    out = Path(root) / "obj_models" / f"{split}.pkl"
    atomic_pickle(out, models)
    mug_meta = {}
    for s in SPLITS:
        for meta in lib.instances(s, "mug"):
            mug_meta[meta.model_id] = [np.asarray(meta.mug_T0, dtype=np.float64), float(meta.mug_s0)]
    atomic_pickle(Path(root) / "obj_models" / "mug_meta.pkl", mug_meta)
    return out
