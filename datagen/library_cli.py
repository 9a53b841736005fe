"""`datagen meshes`: write instances into a mesh library, resumable, then its SPD point sets."""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from common.errors import UserError
from common.fileio import ensure_dir
from datagen.categories import NOCS, CategorySet, check_category, check_split
from datagen.library import category_files, generate_instance, is_complete, model_id, write_instance, write_obj_models


def check_mesh_folders(categories: CategorySet, counts: dict[str, int], library: str | Path | None = None) -> None:
    """Before anything is written: a user's generator module imports and draws an instance; every category from
    meshes (a mesh folder, ShapeNetCore) has ``counts[split]`` meshes in each split, and each of those meshes
    loads and normalises; ``library`` (when given) holds no instances of the set's names from other sources.
    One UserError naming the module, file or library otherwise."""
    import numpy as np

    from datagen.library import _raw_shape, check_one_source, mesh_file_shape, no_source

    for cat in categories:
        if not cat.source:
            raise no_source(cat)
        if cat.generator and not cat.generator.startswith("datagen.shapes."):
            try:
                _raw_shape(cat, "train", 0, np.random.default_rng(0))
            except UserError:
                raise
            except Exception as e:  # the user's code: any error is one line naming it
                raise UserError(f"category '{cat.name}': {cat.generator}.generate failed "
                                f"({type(e).__name__}: {e})") from None
        if not cat.from_meshes:
            continue
        files = category_files(cat)
        for split, n in counts.items():
            if n > len(files[split]):
                raise UserError(f"category '{cat.name}': {cat.meshes or cat.shapenet} has {len(files[split])} "
                                f"{split} meshes, {n} asked for (meshes.{split}); add meshes or ask for fewer")
            for f in files[split][:n]:
                mesh_file_shape(cat, f, np.random.default_rng(0))
    if library is not None:
        check_one_source(library, categories)


def make_meshes(category: str, split: str, count: int, out: str | Path, seed: int = 0,
                progress: bool = True, categories: CategorySet = NOCS, check: bool = True) -> list[str]:
    """Writes instances 0..count-1 of each requested category of ``categories`` (skipping complete ones).
    ``check`` False: the caller has run ``check_mesh_folders`` for this split already.

    Returns the model ids of the requested instances.
    """
    names = categories.names if category == "all" else (check_category(category, categories),)
    check_split(split)
    if count <= 0:
        raise UserError(f"--count must be positive, got {count}")
    if check:
        check_mesh_folders(categories if category == "all" else CategorySet((categories[category],)),
                           {split: count}, out)
    root = ensure_dir(out)
    todo = [(c, i) for c in names for i in range(count)]
    ids = []
    bar = tqdm(todo, desc=f"meshes {split}", unit="mesh", disable=not progress, leave=False)
    for cat, i in bar:
        if not is_complete(root, cat, split, i, seed, categories):
            write_instance(root, generate_instance(cat, split, i, seed, categories))
        ids.append(model_id(cat, split, i, seed))
    write_obj_models(root, split)
    return ids
