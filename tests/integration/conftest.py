"""Fixtures of the rendering tests: a real mesh library and a tiny rendered dataset (session-wide).

The library comes from the real generators (``make_meshes``: 2 instances per category, train and
val); the dataset is rendered from configs/tiny.yaml with the real OSMesa renderer.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from datagen.dataset_config import DatasetConfig, load_dataset_config
from tests.helpers import REPO

TINY = REPO / "configs" / "tiny.yaml"


@pytest.fixture(scope="session")
def library(tmp_path_factory) -> Path:
    from datagen.library_cli import make_meshes

    root = tmp_path_factory.mktemp("meshes")
    for split in ("train", "val"):
        make_meshes(category="all", split=split, count=2, out=root, seed=0, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_config(library) -> DatasetConfig:
    return dataclasses.replace(load_dataset_config(TINY), meshes=str(library))


@pytest.fixture(scope="session")
def tiny_dataset(tiny_config, tmp_path_factory) -> Path:
    """configs/tiny.yaml rendered as one shard, one process: the reference the other tests compare to."""
    from datagen.shard_writer import render_shard

    root = tmp_path_factory.mktemp("tiny")
    render_shard(tiny_config, shard=0, num_shards=1, out=root)
    return root


def _frame_files(root: Path) -> dict[str, bytes]:
    """Every file under the split folders of a dataset root, by relative path."""
    out = {}
    for split in ("train", "val", "test"):
        d = root / split
        if d.is_dir():
            for p in sorted(d.rglob("*")):
                if p.is_file():
                    out[str(p.relative_to(root))] = p.read_bytes()
    return out


@pytest.fixture(scope="session")
def frame_files():
    """A function: dataset root -> {relative path: bytes} of every frame file."""
    return _frame_files
