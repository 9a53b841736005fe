"""A train-eval run folder opened for prediction: its networks, config, priors and training sizes.

A run folder stands alone: its config is rebuilt with the categories as the checkpoint records them
(``run_config``), so a folder copied without its mesh folders, ShapeNetCore or generator modules predicts as
it did where it was trained. The priors are the run's own ``priors.npy`` (made again from the config for a
run folder older than that file) and must be those the checkpoint was trained with.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from common.errors import UserError
from datagen.categories import CategorySet


class RunModels(NamedTuple):
    cfg: Any  # PipelineConfig
    net: Any  # the pose network, eval mode
    mcfg: Any  # its ModelConfig
    priors: np.ndarray  # (K, nv_prior, 3), the run's own
    detector: Any  # a detector of train.open_detector (Mask R-CNN or depth), or None with --masks
    dc: Any  # its DetectorConfig (the run config's thresholds), or None
    size_range: np.ndarray | None  # (K, 2) the training sizes the scale check keeps to (pipelines.data.size_prior)
    categories: Any  # the datagen.categories.CategorySet the checkpoint was trained for


def run_config(path: Path, cats: CategorySet, what: str, overrides: Sequence[str] = ()):
    """A run's config with its categories as ``what`` (its checkpoint) records them: name, symmetry, size range,
    synset, class id by order. Predicting needs no category's source, so a run folder copied alone (without its
    mesh folders, ShapeNetCore or generator modules) predicts as it did where it was trained. ``overrides``:
    ``eval.KEY=VALUE`` strings (how the poses are recovered; the networks are the checkpoints')."""
    from common.configtools import apply_overrides, read_yaml_mapping
    from datagen.categories import described_entries
    from pipelines.config import pipeline_config_from_dict

    for item in overrides:
        if not item.startswith("eval."):
            raise UserError(f"--set {item}: pipeline predict takes eval.* keys only (the run's networks are fixed)")
    raw = apply_overrides(read_yaml_mapping(path), overrides, f"{path} --set")
    data = raw.get("data")
    if isinstance(data, dict):
        entries = list(data.get("categories") or ())
        named = [e if isinstance(e, str) else e.get("name") if isinstance(e, dict) else None for e in entries]
        differs = (len(entries) != len(cats) or any(n and n != c for n, c in zip(named, cats.names))) if entries \
            else not cats.is_nocs
        if differs:
            listed = ", ".join(n or "?" for n in named) if entries else "the NOCS six"
            raise UserError(f"{what} was made for the categories [{', '.join(cats.names)}], its run's config {path} "
                            f"lists [{listed}]")
        raw = dict(raw, data=dict(data, categories=described_entries(cats)))
    return pipeline_config_from_dict(raw, str(path))


def load_run(run: str | Path, device: str, detector: bool, overrides: Sequence[str] = ()) -> RunModels:
    """The networks, configs and priors of a train-eval run folder; ``overrides``: its config's eval.* keys."""
    from pipelines.checkpoints import checkpoint_categories, load_model
    from pipelines.detection.train import checkpoint_path, open_detector
    from pipelines.device import resolve_device

    run = Path(run)
    if not (run / "config.yaml").is_file():
        raise UserError(f"{run} is not a run folder of pipeline run train-eval (no config.yaml)")
    ckpt = run / "checkpoints" / "last.pt"
    if not ckpt.is_file():
        raise UserError(f"run folder {run} has no pose checkpoint ({ckpt})")
    net, mcfg, state = load_model(ckpt)
    cats = checkpoint_categories(state, ckpt)
    cfg = run_config(run / "config.yaml", cats, f"checkpoint {ckpt}", overrides)
    if mcfg.n_cat != len(cats):
        raise UserError(f"{ckpt} has {mcfg.n_cat} category heads for its {len(cats)} categories")
    dev = resolve_device(device)
    net = net.to(dev).eval()
    pri = run / "priors.npy"
    if pri.is_file():
        priors = np.load(pri)
    else:  # runs made before the run folder kept its priors
        from pipelines.data.prepare import ensure_priors

        priors, _ = ensure_priors(cfg)
    from pipelines.checkpoints import check_priors

    check_priors(state, priors, f"checkpoint {ckpt}")
    if priors.shape != (len(cats), mcfg.nv_prior, 3):
        raise UserError(f"{pri}: priors are {priors.shape}, the checkpoint needs {(len(cats), mcfg.nv_prior, 3)}")
    det = dc = None
    if detector:
        dpath = checkpoint_path(run)
        if not dpath.is_file():
            raise UserError(f"run folder {run} has no detector checkpoint ({dpath}); give --masks DIR instead")
        # the run's thresholds (its checkpoint's architecture is checked against the run's config)
        det, _ = open_detector(dpath, expect=cfg.detector, thresholds=cfg.detector, categories=cats)
        dc = det.dc
        det = det.to(dev)
    from pipelines.data.size_prior import checkpoint_size_range

    return RunModels(cfg, net, mcfg, priors, det, dc, checkpoint_size_range(state, f"checkpoint {ckpt}", len(cats)),
                     cats)
