"""configs/tiny.yaml, its paths moved into a tmp folder, shared by the end-to-end tests (real OSMesa renders)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
TINY = yaml.safe_load((REPO / "configs" / "tiny.yaml").read_text())


def write_config(folder: Path, **overrides) -> Path:
    """configs/tiny.yaml with its meshes and frames under ``folder`` and sections updated by ``overrides``."""
    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in TINY.items()}
    cfg["data"] = dict(TINY["data"], meshes=str(folder / "meshes"))
    cfg["dataset"] = str(folder / "frames")
    for key, value in overrides.items():
        cfg[key] = dict(cfg.get(key, {}), **value) if isinstance(value, dict) else value
    path = folder / f"config_{len(list(folder.glob('config_*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def ground_truth_items(folder: Path, img_size: int = 64, n_pts: int = 256):
    """(source, item) for every frame of both splits of the tiny world in ``folder``: ``EvalDataset``
    items, ground-truth samples included."""
    from pipelines.config import load_pipeline_config
    from pipelines.data.datasets import EvalDataset
    from pipelines.data.frames import open_source
    from pipelines.data.prepare import ensure_priors

    cfg = load_pipeline_config(write_config(folder))
    priors, _ = ensure_priors(cfg)
    for split in ("train", "val"):
        source = open_source(cfg.dataset_root, split)
        ds = EvalDataset(source, priors, img_size, n_pts)
        for k in range(len(ds)):
            yield source, ds[k]


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    """Meshes, priors and frames of the tiny config, made once per test session."""
    from pipelines.config import load_pipeline_config
    from pipelines.data.prepare import ensure_dataset, ensure_meshes, ensure_priors

    folder = tmp_path_factory.mktemp("tiny")
    cfg = load_pipeline_config(write_config(folder))
    ensure_meshes(cfg)
    ensure_priors(cfg)
    ensure_dataset(cfg, workers=1)
    return folder
