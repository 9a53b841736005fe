"""A category's instances from a user's copy of ShapeNetCore: its two layouts, its axes, its splits.

Config entry (``data.categories``)::

    {name: mug, shapenet: PATH, synset: '03797390', val: [ids], test: [ids], train: [ids],
     val_fraction: 0.2, split_seed: 0, max_faces: 200000, size: [s, l], materials: [...]}

``PATH`` is the ShapeNetCore root that holds the synset folders. Both layouts are read, model by
model: v1 ``SYNSET/ID/model.obj`` and v2 ``SYNSET/ID/models/model_normalized.obj`` (a model folder
with both is read as v1); folders without either are not models and are passed over. The six NOCS
names know their synsets (bottle 02876657, bowl 02880940, camera 02942699, can 02946921, laptop
03642806, mug 03797390) and keep their built-in symmetry and size range; another name gives its
synset, symmetry and size.

Axes. NOCS's object frame is ShapeNetCore v1's: CAMERA's instances are v1's ``model.obj`` as they
come (y up, the mug's handle on +x). v2's ``model_normalized.obj`` is v1 turned by 90 degrees about y
(x_v2 = z_v1, z_v2 = -x_v1), so its +x is NOCS's +z. ``AXES`` keeps the mapping per synset and
version as (up, front): the mesh axes that become NOCS +y and +z; a synset not listed takes the
default row. Every model is then normalised as a mesh folder's are (datagen/user_meshes.py): tight
box centred, diagonal 1, metric diagonal drawn in the size range.

Splits: ``val`` / ``test`` / ``train`` list model ids (e.g. NOCS's CAMERA lists); without ``train``,
train is every model not in val or test; without any list, a draw seeded by ``split_seed`` puts
``val_fraction`` of the models into val. A split keeps its list's order (else the ids' sorted
order), so instance k of a split is the same model in every run.
"""

from __future__ import annotations

from pathlib import Path

from common.errors import UserError

V1_FILE = "model.obj"
V2_FILE = "models/model_normalized.obj"
_DEFAULT = {1: ("+y", "+z"), 2: ("+y", "+x")}
AXES: dict[str, dict[int, tuple[str, str]]] = {
    synset: dict(_DEFAULT) for synset in ("02876657", "02880940", "02942699", "02946921", "03642806", "03797390")
}


def model_files(root: str | Path, synset: str) -> dict[str, Path]:
    """{model id: its mesh file} of a synset, sorted by id (see the module doc for the layouts)."""
    folder = Path(root) / synset
    if not Path(root).is_dir():
        raise UserError(f"ShapeNetCore root not found: {root}")
    if not folder.is_dir():
        raise UserError(f"ShapeNetCore root {root} has no synset folder {synset}")
    out = {}
    for d in sorted(p for p in folder.iterdir() if p.is_dir()):
        for rel in (V1_FILE, V2_FILE):
            if (d / rel).is_file():
                out[d.name] = d / rel
                break
    if not out:
        raise UserError(f"{folder} holds no ShapeNetCore model ({{id}}/{V1_FILE} or {{id}}/{V2_FILE})")
    return out


def version(path: str | Path) -> int:
    """The layout a model file comes from: 1 or 2."""
    return 2 if Path(path).name == Path(V2_FILE).name else 1


def axes(synset: str, path: str | Path) -> tuple[str, str]:
    """(up, front): the model file's axes that become NOCS +y and +z."""
    return AXES.get(synset, _DEFAULT)[version(path)]
