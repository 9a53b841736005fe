"""`datagen export`: a rendered NOCS-layout dataset converted for the rest of the field, BOP scenes or COCO
instance annotations, into a new folder; the dataset itself is only read.

    datagen export --format bop  --dataset DIR --out DIR [--split NAME ...] [--meshes LIBRARY] [--overwrite]
    datagen export --format coco --dataset DIR --out DIR [--split NAME ...] [--overwrite]

``--out`` is the destination: a new (or empty) folder, or with ``--overwrite`` one to replace. The
export is written into a temporary folder beside it and renamed into place when whole, so an
interrupted export leaves no half folder under ``--out``. The formats: datagen/bop.py, datagen/coco.py.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from common.errors import UserError
from common.fileio import atomic_dir
from datagen.categories import CategorySet

FORMATS = ("bop", "coco")


@dataclass(frozen=True)
class Dataset:
    """A rendered dataset as the exporters read it."""

    root: Path
    categories: CategorySet
    intrinsics: dict  # fx, fy, cx, cy, width, height
    frames: dict[str, list[str]]  # split -> its frame prefixes relative to the root, in order

    def meshes_named(self) -> str:
        """The mesh library its datagen_config.yaml names (data.meshes, as given when it was rendered)."""
        import yaml

        path = self.root / "datagen_config.yaml"
        try:
            return str(yaml.safe_load(path.read_text())["data"]["meshes"])
        except (OSError, KeyError, TypeError, yaml.YAMLError):
            raise UserError(f"{path}: missing or without data.meshes (the mesh library the dataset was rendered "
                            f"from); give the library with --meshes DIR") from None


def open_dataset(root: str | Path, splits: tuple[str, ...] = ()) -> Dataset:
    """A rendered dataset (``datagen render``'s folder: dataset.json, intrinsics.json, <split>_list.txt) and the
    splits to export (all it has by default); one line when ``root`` is not one."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"dataset folder not found: {root}")
    if not (root / "dataset.json").is_file() or not (root / "intrinsics.json").is_file():
        raise UserError(f"{root} is not a dataset of datagen render (no dataset.json / intrinsics.json)")
    have = [s for s in ("train", "val", "test") if (root / f"{s}_list.txt").is_file()]
    for s in splits:
        if s not in have:
            raise UserError(f"dataset {root} has no split '{s}' (it has: {', '.join(have) or 'none'})")
    chosen = tuple(splits) or tuple(have)
    if not chosen:
        raise UserError(f"{root} is not a dataset of datagen render (no <split>_list.txt)")
    frames = {s: (root / f"{s}_list.txt").read_text().split() for s in chosen}
    intr = json.loads((root / "intrinsics.json").read_text())
    cats = root / "categories.json"  # absent: the NOCS six
    try:
        categories = CategorySet.from_description(json.loads(cats.read_text()) if cats.is_file() else None, str(cats))
    except ValueError as e:
        raise UserError(f"{cats} does not parse ({e})") from None
    return Dataset(root, categories, intr, frames)


def export_dataset(fmt: str, dataset: str | Path, out: str | Path, splits: tuple[str, ...] = (),
                   overwrite: bool = False, meshes: str | None = None, progress: bool = True) -> Path:
    """Writes the export of ``dataset`` in format ``fmt`` into ``out`` (see the module doc); returns ``out``."""
    if fmt not in FORMATS:
        raise UserError(f"unknown export format '{fmt}' (expected one of: {', '.join(FORMATS)})")
    ds = open_dataset(dataset, splits)
    out = Path(out)
    root, dest = ds.root.resolve(), out.resolve()
    if dest == root or root in dest.parents or dest in root.parents:
        raise UserError(f"--out {out} and the dataset {ds.root} overlap (one holds the other); export into a folder "
                        f"of its own")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file; give a folder")
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise UserError(f"--out {out} exists and is not empty; give a new folder or --overwrite to replace it")
    with atomic_dir(out) as tmp:
        if fmt == "bop":
            from datagen.bop import write_bop

            write_bop(ds, tmp, meshes, progress)
        else:
            from datagen.coco import write_coco

            write_coco(ds, tmp, progress)
    return out
