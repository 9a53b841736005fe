"""Category size ranges: the metric sizes of a category's training instances, a prior on a pose's scale.

Not part of SPD or 6D-ViT. The depth check (``pipelines.pose.scale_check``) re-chooses Umeyama's scale
against the depth image; where the object is cut by the image border or its rotation is wrong, no
scale is consistent with the depth and the check's least cost can be a box a quarter or five times
the object's size. The training split says what sizes a category has: a mug is not 60 cm across.
The check then searches only the scales whose box lies within the category's range, widened by
``SIZE_MARGIN`` either way for unseen instances.

Size of an instance: its metric box diagonal ``s |2 max |p||``, with s the label's scale and p the
points of its object model in the prior's frame (mugs in SPD's mug frame), the quantity
``model_size`` and the error split's size ratio measure. A range is (K, 2) [smallest, largest]
metres, one row per category of the set (class id order), nan where the training
frames show none of a category. It is computed when training starts and stored in the checkpoint,
so that evaluation and ``pipeline predict`` on a user's frames have it without the training data.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from datagen.categories import NOCS
from datagen.nocs_io import read_label
from pipelines.data.frames import FrameSource, check_label

SIZE_MARGIN = 1.25  # unseen instances may be this much smaller or larger than the training range
MAX_FRAMES = 2000  # labels read per source (evenly spaced): CAMERA25 has 275k frames, a few hundred models


def model_size(model: np.ndarray) -> np.ndarray:
    """(3,) = 2 max |p| per axis of a model (Nc, 3), NOCS units: the size of its box about the origin."""
    model = np.asarray(model, dtype=np.float64)
    if model.ndim != 2 or model.shape[1] != 3:
        raise ValueError(f"model must have shape (N, 3), got {model.shape}")
    if len(model) == 0:
        raise ValueError("model must have at least one point, got shape (0, 3)")
    return 2.0 * np.abs(model).max(axis=0)


def check_size_range(size_range: np.ndarray, what: str = "size range", n_categories: int = len(NOCS)) -> np.ndarray:
    """``size_range`` as (K, 2) float64 with 0 < lo <= hi (or nan rows), else ValueError naming ``what``."""
    r = np.asarray(size_range, dtype=np.float64)
    if r.shape != (n_categories, 2):
        raise ValueError(f"{what}: expected ({n_categories}, 2) [smallest, largest] metres, got shape {r.shape}")
    known = ~np.isnan(r).any(axis=1)
    if not ((r[known, 0] > 0) & (r[known, 0] <= r[known, 1])).all():
        raise ValueError(f"{what}: expected 0 < smallest <= largest per category, got {r.tolist()}")
    return r


def training_size_range(sources: Sequence[FrameSource], max_frames: int = MAX_FRAMES) -> np.ndarray:
    """(K, 2) [smallest, largest] metric box diagonal per category over the labels of ``sources``.

    Reads at most ``max_frames`` labels of each source, evenly spaced over its frames.
    """
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    sizes: list[list[float]] = [[] for _ in (sources[0].categories if sources else NOCS)]
    seen: set[tuple[str, str]] = set()
    for src in sources:
        if (src.name, str(src.root)) in seen:  # a weighted source is repeated: read it once
            continue
        seen.add((src.name, str(src.root)))
        n = len(src.prefixes)
        picks = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(np.int64)) if n else []
        diag: dict[str, float] = {}  # model id -> |model_size| (NOCS units)
        for k in picks:
            path = f"{src.root / src.prefixes[k]}_label.pkl"
            lab = read_label(path)
            check_label(lab, path, len(sizes))
            for cid, name, s in zip(np.asarray(lab["class_ids"]).reshape(-1), lab["model_list"], lab["scales"]):
                name = str(name)
                if name not in src.models:
                    continue  # the sample builder names such a label; here it only has no size
                if name not in diag:
                    diag[name] = float(np.linalg.norm(model_size(np.asarray(src.models[name]))))
                sizes[int(cid) - 1].append(float(np.asarray(s).reshape(-1)[0]) * diag[name])
    return np.array([[min(v), max(v)] if v else [np.nan, np.nan] for v in sizes])


def admissible(size_range: np.ndarray, cat: int, margin: float = SIZE_MARGIN) -> tuple[float, float] | None:
    """The box diagonals (metres) a pose of category ``cat`` (0-indexed) may have; None where the range has none."""
    lo, hi = np.asarray(size_range, dtype=np.float64)[cat]
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    return float(lo / margin), float(hi * margin)


def checkpoint_size_range(state: dict, what: str, n_categories: int = len(NOCS)) -> np.ndarray | None:
    """The size range a checkpoint was trained with; None for a checkpoint from before ranges were stored."""
    r = state.get("size_range")
    return None if r is None else check_size_range(r, f"{what}: size_range", n_categories)
