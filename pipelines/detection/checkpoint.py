"""Reading a detector checkpoint, checked against the config that loads it (``ARCH_KEYS``).

Both detectors' checkpoints are read here: Mask R-CNN's and the depth detector's.
"""

from __future__ import annotations

from pathlib import Path

from common.configtools import from_dict
from common.errors import UserError
from datagen.categories import CategorySet
from pipelines.checkpoints import checkpoint_categories, read_checkpoint
from pipelines.config import DetectorConfig

# what must match between a checkpoint and the config that loads it (the rest is training schedule)
ARCH_KEYS = {"maskrcnn": ("kind", "backbone", "resolved_norm", "width", "height", "fpn_channels", "anchor_sizes"),
             "depth": ("kind", "crop", "classifier_width")}


def read_detector_checkpoint(path: str | Path, expect: DetectorConfig | None = None,
                             categories: CategorySet | None = None) -> tuple[dict, DetectorConfig]:
    """A detector checkpoint's state and config, checked (kind, category set vs ``categories``, class count,
    architecture vs ``expect``)."""
    state = read_checkpoint(path)
    if state.get("kind") != "detector":
        raise UserError(f"{path} is not a detector checkpoint (it holds a {state.get('kind', 'pose')} network)")
    cats = checkpoint_categories(state, path)
    if categories is not None:
        categories.check_same(cats, f"detector checkpoint {path}")
    if state.get("num_classes") != len(cats) + 1:
        raise UserError(f"detector checkpoint {path} has {state.get('num_classes')} classes, not its "
                        f"{len(cats)} categories + background")
    dc = from_dict(DetectorConfig, state["model_config"], f"{path}: model_config")
    if expect is not None:
        for key in ARCH_KEYS[dc.kind] if dc.kind == expect.kind else ("kind",):
            if getattr(dc, key) != getattr(expect, key):
                name = "norm" if key == "resolved_norm" else key
                raise UserError(f"detector checkpoint {path} has detector.{name} = {getattr(dc, key)!r}, the config "
                                f"asks for {getattr(expect, key)!r}; use a new --out folder or the same config")
    return state, dc
