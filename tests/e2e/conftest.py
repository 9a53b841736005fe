"""The end-to-end tests' world: configs/tiny.yaml's meshes, priors and frames in a tmp folder (real OSMesa renders)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import write_config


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
