"""A tiny rendered dataset and pipeline config shared by the end-to-end tests (real OSMesa renders)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

TINY = {
    "name": "tiny-test",
    "data": {
        "seed": 0,
        "splits": {"train": {"frames": 10}, "val": {"frames": 3, "instances": "val"}},
        "camera": {"width": 320, "height": 240, "fx": 288.75, "fy": 288.75, "cx": 159.5, "cy": 119.5},
        "scene": {"min_objects": 3, "max_objects": 5, "max_distractors": 1},
    },
    "meshes": {"train": 2, "val": 1},
    "priors": {"per_category": 2, "iterations": 5},
    "model": {"rgb": "pixelformer", "point": "pointformer", "variant": "lite", "img_size": 64, "n_pts": 128},
    "train": {"epochs": 2, "batch_size": 4, "iters_per_epoch": 2, "workers": 0, "val_frames": 2},
    "eval": {"box_images": 2},
}


def write_config(folder: Path, **overrides) -> Path:
    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in TINY.items()}
    cfg["data"] = dict(TINY["data"], meshes=str(folder / "meshes"))
    cfg["dataset"] = str(folder / "frames")
    for key, value in overrides.items():
        cfg[key] = dict(cfg.get(key, {}), **value) if isinstance(value, dict) else value
    path = folder / f"config_{len(list(folder.glob('config_*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    """Meshes, priors and frames of the tiny config, made once per test session."""
    from pipelines.config import load_pipeline_config
    from pipelines.run import ensure_dataset, ensure_meshes, ensure_priors

    folder = tmp_path_factory.mktemp("tiny")
    cfg = load_pipeline_config(write_config(folder))
    ensure_meshes(cfg)
    ensure_priors(cfg)
    ensure_dataset(cfg, workers=1)
    return folder
