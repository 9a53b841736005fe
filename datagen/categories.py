"""The six NOCS categories, their ids and the facts every stage shares.

Class ids follow NOCS: 1..6 = bottle, bowl, camera, can, laptop, mug; 0 is background or a
distractor. Models and priors index categories 0..5 in the same order. ShapeNet synset ids are
kept so that ``_meta.txt`` lines look like CAMERA's (``inst_id class_id synset model_id``).
"""

from __future__ import annotations

from common.errors import UserError

CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
CLASS_IDS: dict[str, int] = {name: i + 1 for i, name in enumerate(CATEGORIES)}
SYNSETS: dict[str, str] = {
    "bottle": "02876657",
    "bowl": "02880940",
    "camera": "02942699",
    "can": "02946921",
    "laptop": "03642806",
    "mug": "03797390",
}
# Objects that look the same after any rotation about their y axis (mug: only when its handle is hidden).
SYMMETRIC: frozenset[str] = frozenset({"bottle", "bowl", "can"})
SPLITS: tuple[str, ...] = ("train", "val", "test")


def check_category(name: str) -> str:
    if name not in CATEGORIES:
        raise UserError(f"unknown category '{name}' (expected one of: {', '.join(CATEGORIES)}, or all)")
    return name


def check_split(name: str) -> str:
    if name not in SPLITS:
        raise UserError(f"unknown split '{name}' (expected one of: {', '.join(SPLITS)})")
    return name
