"""The category registry: what each category is, where its instances come from, and category sets.

A ``Category`` says its name, where its instances come from (its source: a generator module with
``generate(rng) -> Shape``, a folder of the user's meshes, see datagen/user_meshes.py, or a synset
of a ShapeNetCore copy, see datagen/shapenet.py), its symmetry about the NOCS y axis, its size range
(the metric diagonal of the tight box, metres), and for meshes the materials drawn where a mesh
brings none. ``BUILTIN`` holds the six NOCS categories and the procedural teapot. A category known
only by its facts (``described``: a checkpoint's or a dataset's record) has no source: it serves
frames and networks made elsewhere, and making instances of it is an error.

A ``CategorySet`` is the ordered list of categories a config uses (``data.categories``). Class ids
are 1..K in its order, 0 is background or a distractor; models, priors (K, 1024, 3) and metrics
index categories 0..K-1 in the same order. The default set is the six NOCS categories in NOCS
order (1..6 = bottle, bowl, camera, can, laptop, mug), which keeps every file as NOCS writes it. A
set of those six names, in that order, with their symmetries and synsets, is NOCS's six whatever
their source (``is_nocs``: e.g. the six from ShapeNetCore), so NOCS's files, readers and the real
CAMERA25 / REAL275 data serve it.
ShapeNet synset ids of the six are kept so that ``_meta.txt`` lines look like CAMERA's
(``inst_id class_id synset model_id``); other categories get a synset-like id of 8 digits
starting with 9, from their name, unless they name their own.

Symmetry (``Symmetry.parse``): ``none``; ``continuous`` (any rotation about y); ``N-fold`` (the
rotations by 2 pi k / N about y, N >= 2). ``hidden_symmetric`` marks the mug: continuous while
its handle is hidden, as the NOCS protocol scores it.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import UserError

SPLITS: tuple[str, ...] = ("train", "val", "test")
MAX_FACES = 200_000  # a category's max_faces by default: the faces rendered of one instance (datagen/mesh_import.py)


@dataclass(frozen=True)
class Symmetry:
    """A category's symmetry about its y axis: folds 1 = none, 0 = continuous, N >= 2 = N-fold."""

    folds: int = 1

    @staticmethod
    def parse(text: object, where: str = "symmetry") -> Symmetry:
        s = str(text).strip().lower().replace("_", "-").replace(" ", "-")
        if s == "none":
            return Symmetry(1)
        if s == "continuous":
            return Symmetry(0)
        n = s[: -len("-fold")] if s.endswith("-fold") else ""
        if n.isdigit() and int(n) >= 2:
            return Symmetry(int(n))
        raise UserError(f"{where}: symmetry {text!r} does not parse (expected none, continuous or N-fold "
                        f"with N >= 2, e.g. 4-fold)")

    @property
    def continuous(self) -> bool:
        return self.folds == 0

    def __str__(self) -> str:
        return {0: "continuous", 1: "none"}.get(self.folds, f"{self.folds}-fold")


@dataclass(frozen=True)
class Category:
    """One category of the registry (see the module doc)."""

    name: str
    symmetry: Symmetry
    size: tuple[float, float]  # metres: the range of the tight box's diagonal
    generator: str = ""  # module with generate(rng) -> datagen.shapes.base.Shape
    meshes: str = ""  # or a folder of meshes (datagen/user_meshes.py)
    synset: str = ""  # "" = derived from the name
    hidden_symmetric: bool = False  # continuous while a part (the mug's handle) is hidden
    can_lie: bool = False  # may lie on its side in a scene (bottles, cans)
    materials: tuple[str, ...] = ("plastic", "ceramic", "metal")  # mesh folders: drawn where a mesh has none
    up: str = "+y"  # mesh folders: the mesh axis that is NOCS +y
    front: str = "+z"  # mesh folders: the mesh axis that is NOCS +z
    val: tuple[str, ...] = ()  # mesh folders: the files of the val split (else a seeded draw)
    test: tuple[str, ...] = ()
    val_fraction: float = 0.2  # mesh folders without lists: the share drawn into val
    split_seed: int = 0
    shapenet: str = ""  # or a ShapeNetCore root, its synset folder ``synset_id`` (datagen/shapenet.py)
    train: tuple[str, ...] = ()  # ShapeNet: the model ids of the train split (else all not in val / test)
    max_faces: int = MAX_FACES  # meshes: decimated above this for rendering (datagen/mesh_import.py)

    @property
    def source(self) -> str:
        """Where the instances come from: 'generator <module>', 'mesh folder', 'ShapeNetCore' or '' (described)."""
        if self.generator:
            return f"generator {self.generator}"
        return "mesh folder" if self.meshes else "ShapeNetCore" if self.shapenet else ""

    @property
    def from_meshes(self) -> bool:
        """Instances are files of the user's (a mesh folder or ShapeNetCore), one a mesh."""
        return bool(self.meshes or self.shapenet)

    @property
    def synset_id(self) -> str:
        return self.synset or SYNSETS.get(self.name) or f"9{zlib.crc32(self.name.encode()) % 10**7:07d}"

    @property
    def seed_key(self) -> int:
        """The category's term in an instance's seed: its NOCS index for the six, else from its name."""
        return NOCS_NAMES.index(self.name) if self.name in NOCS_NAMES else 1000 + zlib.crc32(self.name.encode())


NOCS_NAMES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
SYNSETS: dict[str, str] = {
    "bottle": "02876657",
    "bowl": "02880940",
    "camera": "02942699",
    "can": "02946921",
    "laptop": "03642806",
    "mug": "03797390",
}
_CONT, _NONE = Symmetry(0), Symmetry(1)
BUILTIN: dict[str, Category] = {c.name: c for c in (
    Category("bottle", _CONT, (0.20, 0.36), "datagen.shapes.bottle", can_lie=True),
    Category("bowl", _CONT, (0.16, 0.31), "datagen.shapes.bowl"),
    Category("camera", _NONE, (0.11, 0.28), "datagen.shapes.camera"),
    Category("can", _CONT, (0.11, 0.21), "datagen.shapes.can", can_lie=True),
    Category("laptop", _NONE, (0.44, 0.64), "datagen.shapes.laptop"),
    Category("mug", _NONE, (0.13, 0.24), "datagen.shapes.mug", hidden_symmetric=True),
    Category("teapot", _NONE, (0.18, 0.34), "datagen.shapes.teapot"),
)}


@dataclass(frozen=True)
class CategorySet:
    """The ordered categories of a config: class id k + 1 is ``categories[k]``."""

    categories: tuple[Category, ...]

    def __post_init__(self) -> None:
        if not self.categories:
            raise UserError("a category set needs at least one category")
        seen: set[str] = set()
        for c in self.categories:
            if c.name in seen:
                raise UserError(f"category '{c.name}' appears twice in the category set")
            seen.add(c.name)

    def __len__(self) -> int:
        return len(self.categories)

    def __iter__(self):
        return iter(self.categories)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.categories)

    @property
    def is_nocs(self) -> bool:
        """NOCS's six by their facts, whatever their source (what NOCS files, readers and real data assume)."""
        return _facts(self) == _facts(NOCS)

    @property
    def is_builtin_nocs(self) -> bool:
        """The six NOCS categories as built in: the default set, sources included."""
        return self.categories == NOCS.categories

    def __getitem__(self, name: str) -> Category:
        for c in self.categories:
            if c.name == name:
                return c
        raise UserError(f"unknown category '{name}' (expected one of: {', '.join(self.names)})")

    def index(self, name: str) -> int:
        """0-based index of a category (models, priors)."""
        return self.names.index(self[name].name)

    def class_id(self, name: str) -> int:
        return self.index(name) + 1

    def folds(self) -> tuple[int, ...]:
        """Per category (index order): 1 none, 0 continuous, N N-fold."""
        return tuple(c.symmetry.folds for c in self.categories)

    def continuous_ids(self) -> tuple[int, ...]:
        """0-based indices of the continuously symmetric categories."""
        return tuple(i for i, c in enumerate(self.categories) if c.symmetry.continuous)

    def hidden_symmetric_ids(self) -> tuple[int, ...]:
        return tuple(i for i, c in enumerate(self.categories) if c.hidden_symmetric)

    def describe(self) -> list[dict]:
        """The set as plain data: what datasets (categories.json), checkpoints and runs record of it."""
        return [{"name": c.name, "symmetry": str(c.symmetry), "hidden_symmetric": c.hidden_symmetric,
                 "synset": c.synset_id, "size": list(c.size)} for c in self.categories]

    @staticmethod
    def from_description(desc: list[dict] | None, where: str = "category description") -> CategorySet:
        """The set ``describe`` wrote (None: the NOCS six); its categories know no generator or folder."""
        if desc is None:
            return NOCS
        try:
            cats = tuple(Category(str(d["name"]), Symmetry.parse(d["symmetry"], where), tuple(d["size"]),
                                  synset=str(d["synset"]), hidden_symmetric=bool(d["hidden_symmetric"]))
                         for d in desc)
        except (KeyError, TypeError) as e:
            raise UserError(f"{where}: not a category description ({type(e).__name__}: {e})") from None
        out = CategorySet(cats)
        return NOCS if out.describe() == NOCS.describe() else out

    def same_as(self, other: CategorySet) -> bool:
        """The same categories in the same order, with the same symmetries and synsets."""
        return self.describe() == other.describe()

    def check_same(self, other: CategorySet, what: str, mine: str = "this config") -> None:
        """One clear line when ``other`` (what ``what`` was made for) differs from this set."""
        if not self.same_as(other):
            diff = "" if other.names != self.names else " (same names, other symmetries, synsets or sizes)"
            raise UserError(f"{what} was made for the categories [{', '.join(other.names)}], {mine} has "
                            f"[{', '.join(self.names)}]{diff}")


NOCS = CategorySet(tuple(BUILTIN[n] for n in NOCS_NAMES))


def _facts(cats: CategorySet) -> list[tuple]:
    return [(c.name, c.symmetry, c.hidden_symmetric, c.synset_id) for c in cats]

# The NOCS set's facts as constants: what the readers of CAMERA25 / REAL275 and NOCS-only code use.
CATEGORIES: tuple[str, ...] = NOCS.names
CLASS_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(CATEGORIES)}
SYMMETRIC: frozenset[str] = frozenset(c.name for c in NOCS if c.symmetry.continuous)


_OMIT = {"omit_default": True}  # keys written out only when set: configs without them hash as before


@dataclass(frozen=True)
class CategoryEntry:
    """A category of ``data.categories`` given as a mapping (a string names a BUILTIN one)."""

    name: str = ""
    generator: str = ""  # a module with generate(rng) -> Shape
    meshes: str = ""  # or a folder of meshes; its category.yaml gives the keys left out here
    symmetry: str = ""
    size: tuple[float, float] | None = None
    synset: str = ""
    can_lie: bool | None = None
    materials: tuple[str, ...] | None = None
    # or a ShapeNetCore root; the keys below serve it (a mesh folder's category.yaml has its own; max_faces here
    # overrides the folder's)
    shapenet: str = field(default="", metadata=_OMIT)
    train: tuple[str, ...] | None = field(default=None, metadata=_OMIT)  # model ids of each split
    val: tuple[str, ...] | None = field(default=None, metadata=_OMIT)
    test: tuple[str, ...] | None = field(default=None, metadata=_OMIT)
    val_fraction: float | None = field(default=None, metadata=_OMIT)
    split_seed: int | None = field(default=None, metadata=_OMIT)
    max_faces: int | None = field(default=None, metadata=_OMIT)
    # or no source: the category's facts alone, as a checkpoint or dataset records them
    described: bool = field(default=False, metadata=_OMIT)


def resolve_categories(entries: tuple, where: str = "data.categories") -> CategorySet:
    """The CategorySet of ``data.categories``: () = the NOCS six; each entry a BUILTIN name or a CategoryEntry."""
    if not entries:
        return NOCS
    cats = []
    for k, e in enumerate(entries):
        key = f"{where}[{k}]"
        if isinstance(e, str):
            if e not in BUILTIN:
                raise UserError(f"{key}: unknown category '{e}' (built in: {', '.join(BUILTIN)}; or give a mapping "
                                f"with generator:, meshes: or shapenet:)")
            cats.append(BUILTIN[e])
        else:
            if isinstance(e, dict):  # plain data (a mapping of CategoryEntry's keys)
                from common.configtools import from_dict

                e = from_dict(CategoryEntry, e, where, prefix=key + ".")
            cats.append(_from_entry(e, key))
    seen: dict[str, int] = {}
    for k, c in enumerate(cats):
        if c.name in seen:
            raise UserError(f"{where}[{k}]: duplicate category name '{c.name}' (also {where}[{seen[c.name]}])")
        seen[c.name] = k
    return CategorySet(tuple(cats))


def _from_entry(e: CategoryEntry, key: str) -> Category:
    sources = [k for k in ("generator", "meshes", "shapenet") if getattr(e, k)]
    if len(sources) > 1 or (not sources and not e.described) or (sources and e.described):
        raise UserError(f"{key}: give exactly one of generator: (a module), meshes: (a folder) or shapenet: (a "
                        f"ShapeNetCore root), or described: true with name, symmetry and size")
    if not e.shapenet:
        for k in ("train", "val", "test", "val_fraction", "split_seed", "max_faces"):
            if getattr(e, k) is not None and not (k == "max_faces" and e.meshes):
                raise UserError(f"{key}.{k}: serves a shapenet: entry (a mesh folder's category.yaml gives its own)")
    base: dict = {}
    if e.meshes:
        from datagen.user_meshes import read_category_yaml

        base = read_category_yaml(Path(e.meshes))
    elif e.name in BUILTIN and not e.described:
        # a built-in name keeps its generator; a ShapeNet source may serve it, with its facts
        b = BUILTIN[e.name]
        if e.generator and e.generator != b.generator:  # the library keeps instances by category name
            raise UserError(f"{key}: '{e.name}' is a built-in category made by {b.generator}; a category of "
                            f"another generator needs another name")
        base = {"name": b.name, "symmetry": str(b.symmetry), "size": b.size, "can_lie": b.can_lie}
    over = {k: v for k, v in (("name", e.name), ("symmetry", e.symmetry), ("size", e.size), ("synset", e.synset),
                              ("can_lie", e.can_lie), ("materials", e.materials)) if v not in ("", None)}
    spec = {**base, **over}
    name = str(spec.get("name", ""))
    if e.meshes and name in BUILTIN:
        raise UserError(f"{key}: the mesh folder {e.meshes} is named '{name}', a built-in category; give it "
                        f"another name (category.yaml's name:)")
    if not name or not name.replace("_", "").replace("-", "").isalnum() or not name[0].isalpha():
        raise UserError(f"{key}.name: a category needs a name of letters, digits, '-' or '_' starting with a "
                        f"letter, got {name!r}")
    if "symmetry" not in spec:
        raise UserError(f"{key}.symmetry: missing (none, continuous or N-fold)")
    if "size" not in spec:
        raise UserError(f"{key}.size: missing ([smallest, largest] diagonal in metres)")
    size = tuple(float(x) for x in spec["size"])
    if len(size) != 2 or not 0 < size[0] <= size[1] <= 10:
        raise UserError(f"{key}.size must be [smallest, largest] metres with 0 < smallest <= largest <= 10, "
                        f"got {list(spec['size'])}")
    synset = str(spec.get("synset", ""))
    if synset and not (synset.isdigit() and len(synset) == 8):
        raise UserError(f"{key}.synset must be 8 digits, got {synset!r}")
    if e.shapenet and not (synset or SYNSETS.get(name)):
        raise UserError(f"{key}.synset: missing (the ShapeNetCore synset of '{name}', 8 digits, e.g. '03797390' "
                        f"for mugs)")
    from datagen.materials import MATERIAL_KINDS

    mats = tuple(spec.get("materials", Category.materials))
    bad = [m for m in mats if m not in MATERIAL_KINDS]
    if bad or not mats:
        raise UserError(f"{key}.materials: expected some of {list(MATERIAL_KINDS)}, got {list(mats)}")
    extra = {k: spec[k] for k in ("up", "front", "val", "test", "val_fraction", "split_seed", "max_faces")
             if k in spec}
    if e.shapenet or (e.meshes and e.max_faces is not None):  # the entry's keys over category.yaml's
        extra.update(_shapenet_keys(e, key))
    hidden = BUILTIN[name].hidden_symmetric if name in BUILTIN else False  # the mug's handle only
    return Category(name, Symmetry.parse(spec["symmetry"], f"{key}.symmetry"), size, generator=e.generator,
                    meshes=str(e.meshes), shapenet=str(e.shapenet), synset=synset, hidden_symmetric=hidden,
                    can_lie=bool(spec.get("can_lie", False)), materials=mats, **extra)


def _shapenet_keys(e: CategoryEntry, key: str) -> dict:
    """The split and decimation keys an entry gives (a shapenet: entry's; a mesh folder's max_faces), checked."""
    out: dict = {}
    for k in ("train", "val", "test"):
        v = getattr(e, k)
        if v is not None:
            if len(set(v)) != len(v):
                raise UserError(f"{key}.{k}: a model id is listed twice")
            out[k] = tuple(v)
    if e.val_fraction is not None:
        if not 0 <= e.val_fraction < 1:
            raise UserError(f"{key}.val_fraction must be in [0, 1), got {e.val_fraction}")
        out["val_fraction"] = float(e.val_fraction)
    if e.split_seed is not None:
        out["split_seed"] = int(e.split_seed)
    if e.max_faces is not None:
        if e.max_faces < 100:
            raise UserError(f"{key}.max_faces must be >= 100, got {e.max_faces}")
        out["max_faces"] = int(e.max_faces)
    return out


def described_entries(cats: CategorySet) -> list:
    """``data.categories`` entries of a set by its facts alone (``described``), no source needed; [] for the NOCS six
    as built in."""
    if cats.same_as(NOCS):
        return []
    return [{"name": d["name"], "symmetry": d["symmetry"], "size": d["size"], "synset": d["synset"], "described": True}
            for d in cats.describe()]


def check_category(name: str, categories: CategorySet = NOCS) -> str:
    if name not in categories.names:
        raise UserError(f"unknown category '{name}' (expected one of: {', '.join(categories.names)}, or all)")
    return name


def check_split(name: str) -> str:
    if name not in SPLITS:
        raise UserError(f"unknown split '{name}' (expected one of: {', '.join(SPLITS)})")
    return name
