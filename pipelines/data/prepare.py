"""What a run needs before it trains: the mesh library, the category priors and the rendered frames.

Each is made once and found again: mesh instances and frames are checked one by one (datagen resumes them),
the priors file is named by the categories' hashes, so priors built from instances since regenerated are
never taken for theirs. ``pipeline run train-eval`` calls these first; ``pipeline predict`` calls
``ensure_priors`` for a run folder that predates the run's own ``priors.npy``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from common.errors import UserError
from common.fileio import atomic_write
from pipelines.config import PipelineConfig
from pipelines.console import stage


def ensure_meshes(cfg: PipelineConfig) -> None:
    from datagen.library_cli import check_mesh_folders, make_meshes

    counts = {split: getattr(cfg.meshes, split) for split in ("train", "val", "test")}
    check_mesh_folders(cfg.categories, {s: n for s, n in counts.items() if n}, cfg.data.meshes)  # before any write
    for split, n in counts.items():
        if n:
            make_meshes("all", split, n, cfg.data.meshes, seed=cfg.meshes.seed, progress=False,
                        categories=cfg.categories, check=False)


def fit_priors(priors: np.ndarray, n: int) -> np.ndarray:
    """The priors with ``n`` points each: all of them, or a farthest-point subset (lite models)."""
    from datagen.library import farthest_point_sampling

    if n == priors.shape[1]:
        return priors
    if n > priors.shape[1]:
        raise UserError(f"model.nv_prior is {n} but the priors have {priors.shape[1]} points")
    return np.stack([p[farthest_point_sampling(p.astype(np.float64), n)] for p in priors]).astype(np.float32)


def ensure_priors(cfg: PipelineConfig) -> tuple[np.ndarray, str]:
    """The category priors the model uses, (K, model.nv_prior, 3) for the K categories, and how they were made."""
    priors, how = _priors_file(cfg)
    if cfg.model.nv_prior < priors.shape[1]:
        how += f"; {cfg.model.nv_prior} farthest points of each"
    return fit_priors(priors, cfg.model.nv_prior), how


def _priors_file(cfg: PipelineConfig) -> tuple[np.ndarray, str]:
    from datagen.library import category_hash
    from datagen.priors import build_priors, load_priors

    p = cfg.priors
    if p.source != "build":
        return load_priors(p.source, len(cfg.categories)), f"loaded from {p.source}"
    # The categories' hashes are in the name: after a change to the shape code (or a category's mesh files)
    # the library's instances are regenerated, and priors built from the old ones must not be taken for theirs.
    tag = hashlib.sha256(" ".join(f"{c.name}:{category_hash(c)}" for c in cfg.categories).encode()).hexdigest()[:12]
    path = Path(cfg.data.meshes) / f"priors_n{p.per_category}_s{cfg.meshes.seed}_it{p.iterations}_g{tag}.npy"
    how = (f"Chamfer barycentre of {p.per_category} training instances per category "
           f"({p.iterations} iterations), {path}")
    if path.is_file():
        return load_priors(path, len(cfg.categories)), how
    stage(f"priors: building from {p.per_category} training instances per category")
    priors = build_priors(p.per_category, cfg.meshes.seed, p.iterations, cfg.categories)
    atomic_write(path, lambda f: np.save(f, priors))
    return priors, how


def ensure_dataset(cfg: PipelineConfig, workers: int) -> None:
    from datagen.shard_writer import render_shard

    # runs side by side on one dataset (bench/accuracy.py's two networks) each check it: one at a time
    render_shard(config=cfg.data, shard=0, num_shards=1, out=cfg.dataset_root, frames=None, workers=workers,
                 seed=None, split=None, wait=True)
