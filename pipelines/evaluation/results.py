"""Results pickles (the NOCS layout, one per image) -> the NOCS metrics as JSON.

A results file is a pickled dict (protocol 2, readable by the Python 2 NOCS tools) with
``gt_class_ids`` (N,), ``gt_bboxes`` (N, 4), ``gt_RTs`` (N, 4, 4) = [sR | t] (camera frame, OpenCV,
metres), ``gt_scales`` (N, 3) (model extents, NOCS units), ``gt_handle_visibility`` (N,),
``pred_class_ids`` (M,), ``pred_bboxes`` (M, 4), ``pred_scores`` (M,), ``pred_RTs`` (M, 4, 4),
``pred_scales`` (M, 3); optionally ``image_id`` and ``image_path``. Class ids 1..K follow
the category set (``datagen.categories``; the NOCS six by default). Pickles run code when loaded: only
evaluate results folders you trust.

The JSON written by :func:`evaluate_results` holds fractions in [0, 1] (not percentages):
``{"published": {key: AP}, "corrected": {key: AP}, "per_class": {class: {key: AP (published)}},
"images": n}`` with the keys of ``pipelines.evaluation.metrics.SUMMARY_KEYS``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from common import safe_pickle
from common.errors import UserError
from common.fileio import atomic_pickle, atomic_write_text
from datagen.categories import NOCS, CategorySet
from pipelines.evaluation.metrics import NOCSMetrics, check_result, evaluate


def _load_one(path: Path) -> dict[str, Any]:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UserError(f"cannot read results file {path}: {e.strerror}") from None
    obj = safe_pickle.loads(data, f"results file {path}")  # plain data only: a file from others never runs code
    if not isinstance(obj, Mapping):
        raise UserError(f"results file {path} holds a {type(obj).__name__}, expected a dict")
    try:
        arrays = check_result(obj)
    except ValueError as e:
        raise UserError(f"results file {path}: {e}") from None
    out = dict(obj)
    out.update(arrays)
    return out


def load_results(results_dir: str | Path) -> list[dict[str, Any]]:
    """Every ``*.pkl`` in ``results_dir`` (sorted by name), validated; one dict per image.

    Raises UserError for a missing folder, a folder without pickles, an unreadable pickle, a
    missing key (naming the file and the key) or an array of the wrong shape.
    """
    d = Path(results_dir)
    if not d.exists():
        raise UserError(f"results folder does not exist: {d}")
    if not d.is_dir():
        raise UserError(f"results path is not a folder: {d}")
    files = sorted(p for p in d.glob("*.pkl") if p.is_file())
    if not files:
        raise UserError(f"no results pickles (*.pkl) in {d}")
    return [_load_one(p) for p in files]


def write_results(path: str | Path, result: Mapping[str, Any]) -> None:
    """Writes one image's results dict atomically as a protocol-2 pickle (the NOCS layout).

    ``result`` needs the keys listed in the module docstring (validated, ValueError otherwise);
    arrays are stored as numpy arrays; extra keys (``image_id``, ``image_path``, ...) are kept.
    """
    obj = dict(result)
    obj.update(check_result(result))
    atomic_pickle(path, obj)


def metrics_json(metrics: Mapping[str, NOCSMetrics]) -> dict[str, Any]:
    """{"published", "corrected", "per_class", "images"} from :func:`pipelines.evaluation.metrics.evaluate`'s output."""
    pub = metrics["published"]
    return {"published": pub.summary(), "corrected": metrics["corrected"].summary(),
            "per_class": {c: pub.summary(c) for c in pub.classes}, "images": int(pub.n_images)}


def evaluate_results(results_dir: str | Path, out_json: str | Path, categories: CategorySet = NOCS) -> dict[str, Any]:
    """Loads ``results_dir``, runs the protocol with both IoU formulas (class id k + 1 = ``categories``' k-th)
    and writes ``out_json`` atomically.

    Returns the dict written (see the module docstring).
    """
    results = load_results(results_dir)
    top = max((int(np.max(r["gt_class_ids"], initial=0)) for r in results), default=0)
    if top > len(categories):
        raise UserError(f"{results_dir}: ground truth of class id {top}, but the category set has {len(categories)} "
                        f"([{', '.join(categories.names)}]); give --config of the run that made the results")
    summary = metrics_json(evaluate(results, formulas=("published", "corrected"), categories=categories))
    atomic_write_text(out_json, json.dumps(summary, indent=2) + "\n")
    return summary
