"""`datagen meshes`: write instances into a mesh library, resumable, then its SPD point sets."""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from common.errors import UserError
from common.fileio import ensure_dir
from datagen.categories import CATEGORIES, check_category, check_split
from datagen.library import generate_instance, is_complete, write_instance, write_obj_models


def make_meshes(category: str, split: str, count: int, out: str | Path, seed: int = 0,
                progress: bool = True) -> list[str]:
    """Writes instances 0..count-1 of each requested category (skipping complete ones).

    Returns the model ids of the requested instances.
    """
    cats = CATEGORIES if category == "all" else (check_category(category),)
    check_split(split)
    if count <= 0:
        raise UserError(f"--count must be positive, got {count}")
    root = ensure_dir(out)
    todo = [(c, i) for c in cats for i in range(count)]
    ids = []
    bar = tqdm(todo, desc=f"meshes {split}", unit="mesh", disable=not progress, leave=False)
    for cat, i in bar:
        if not is_complete(root, cat, split, i, seed):
            write_instance(root, generate_instance(cat, split, i, seed))
        from datagen.library import model_id

        ids.append(model_id(cat, split, i, seed))
    write_obj_models(root, split)
    return ids
