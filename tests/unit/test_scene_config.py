"""The dataset config: the `data:` section of a YAML file, with errors naming the key and file."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.errors import UserError
from datagen.dataset_config import DatasetConfig, dataset_config_from_dict, load_dataset_config

REPO = Path(__file__).resolve().parents[2]


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(text)
    return p


def test_shipped_configs_load():
    tiny = load_dataset_config(REPO / "configs" / "tiny.yaml")
    default = load_dataset_config(REPO / "configs" / "default.yaml")
    assert isinstance(tiny, DatasetConfig) and tiny.camera.width <= 320
    c = default.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (640, 480, 577.5, 577.5, 319.5, 239.5)
    assert default.splits["train"].frames >= 100 and default.library_split("val") == "val"


def test_other_sections_are_ignored_and_data_is_required(tmp_path):
    p = _write(tmp_path, "model: {anything: 1}\ntrain: {x: y}\n"
                         "data:\n  meshes: m\n  splits: {train: {frames: 2}}\n")
    cfg = load_dataset_config(p)
    assert cfg.meshes == "m" and cfg.splits["train"].frames == 2
    for text in ("model: {a: 1}\n", "data: 3\n", "- a\n"):
        with pytest.raises(UserError, match="data") as e:
            load_dataset_config(_write(tmp_path, text))
        assert "cfg.yaml" in str(e.value)


@pytest.mark.parametrize("text, key", [
    ("  scene: {max_objectz: 3}\n", "data.scene.max_objectz"),
    ("  scene: {max_objects: many}\n", "data.scene.max_objects"),
    ("  scene: {min_objects: 5, max_objects: 2}\n", "data.scene.max_objects"),
    ("  camera: {distance: [1.0]}\n", "data.camera.distance"),
    ("  camera: {elevation_deg: [10, 95]}\n", "data.camera.elevation_deg"),
    ("  noise: {edge_dropout: 2}\n", "data.noise.edge_dropout"),
    ("  background: {mode: photos}\n", "data.background.mode"),
    ("  output: {png_compression: 11}\n", "data.output.png_compression"),
    ("  colour: red\n", "data.colour"),
])
def test_bad_values_name_the_key_and_the_file(tmp_path, text, key):
    p = _write(tmp_path, "data:\n  meshes: m\n  splits: {train: {frames: 2}}\n" + text)
    with pytest.raises(UserError) as e:
        load_dataset_config(p)
    msg = str(e.value)
    assert key in msg and str(p) in msg and "\n" not in msg


def test_splits_are_checked():
    with pytest.raises(UserError, match="data.splits.train.frames"):
        dataset_config_from_dict({"meshes": "m", "splits": {"train": {"frames": 0}}})
    with pytest.raises(UserError, match="unknown split 'tran'"):
        dataset_config_from_dict({"meshes": "m", "splits": {"tran": {"frames": 3}}})
    with pytest.raises(UserError, match="missing required key 'data.meshes'"):
        dataset_config_from_dict({"splits": {"train": {"frames": 3}}})


def test_paths_are_kept_as_written():
    cfg = dataset_config_from_dict({"meshes": "data/meshes", "splits": {"train": {"frames": 1}},
                                    "background": {"mode": "images", "images": "bg"}})
    assert cfg.meshes == "data/meshes" and cfg.background.images == "bg"
    with pytest.raises(UserError, match="data.background.images"):
        dataset_config_from_dict({"meshes": "m", "splits": {"train": {"frames": 1}},
                                  "background": {"mode": "images"}})
