"""Bad input: one clear error line (CLI: `error: ...`, exit status 2), never a half-written frame."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from common.configtools import to_dict
from common.errors import UserError
from datagen.cli import main
from datagen.dataset_config import BackgroundConfig, SplitConfig
from datagen.shard_writer import render_shard


def _yaml(tmp_path, cfg, **data_changes):
    data = to_dict(cfg)
    for key, value in data_changes.items():
        section, _, field = key.partition("__")
        if field:
            data[section][field] = value
        else:
            data[section] = value
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump({"data": data, "model": {"left": "alone"}}))
    return p


def _cli(capsys, *args):
    rc = main(["render", *map(str, args)])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, [line for line in err if line.startswith("error:")], err


def test_unknown_key_names_the_key_and_file(tmp_path, tiny_config, capsys):
    p = _yaml(tmp_path, tiny_config, scene__max_objectz=4)
    rc, errors, _ = _cli(capsys, "--config", p, "--out", tmp_path / "o")
    assert rc == 2 and len(errors) == 1
    assert "data.scene.max_objectz" in errors[0] and str(p) in errors[0]
    assert not (tmp_path / "o").exists()


def test_missing_library_and_missing_split_instances(tmp_path, tiny_config, capsys):
    p = _yaml(tmp_path, tiny_config, meshes=str(tmp_path / "nowhere"))
    rc, errors, _ = _cli(capsys, "--config", p, "--out", tmp_path / "o")
    assert rc == 2 and "no mesh library" in errors[0]
    cfg = dataclasses.replace(tiny_config, splits={"test": SplitConfig(frames=2, instances="test")})
    with pytest.raises(UserError, match="no 'test' instances"):
        render_shard(cfg, 0, 1, tmp_path / "o2")


def test_background_folder_must_hold_images(tmp_path, tiny_config):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("no pictures here")
    for folder, match in ((empty, "has no images"), (tmp_path / "absent", "not found")):
        cfg = dataclasses.replace(tiny_config, background=BackgroundConfig(mode="images", images=str(folder)))
        with pytest.raises(UserError, match=match):
            render_shard(cfg, 0, 1, tmp_path / "o")
    assert not list((tmp_path / "o").rglob("*_color.png"))


@pytest.mark.parametrize("workers", [1, 2])
def test_impossible_placement_is_a_clear_error(tmp_path, tiny_config, workers):
    scene = dataclasses.replace(tiny_config.scene, support_size=(0.05, 0.05), layout_retries=1)
    cfg = dataclasses.replace(tiny_config, scene=scene, splits={"train": SplitConfig(frames=2)})
    with pytest.raises(UserError, match="data.scene.min_objects") as e:
        render_shard(cfg, 0, 1, tmp_path / "o", workers=workers)
    assert "\n" not in str(e.value)
    assert not list((tmp_path / "o").rglob("*_label.pkl")) and not list((tmp_path / "o").rglob("*_color.png"))


def test_bad_shard_arguments_and_overrides(tmp_path, tiny_config, capsys):
    p = _yaml(tmp_path, tiny_config)
    rc, errors, _ = _cli(capsys, "--config", p, "--out", tmp_path / "o", "--shard", 2, "--num-shards", 2)
    assert rc == 2 and "--shard" in errors[0]
    rc, errors, _ = _cli(capsys, "--config", p, "--out", tmp_path / "o", "--split", "test")
    assert rc == 2 and "not in the config" in errors[0]


def test_a_folder_of_another_dataset_is_refused(tmp_path, tiny_config):
    cfg = dataclasses.replace(tiny_config, splits={"val": SplitConfig(frames=1, instances="val")})
    out = tmp_path / "o"
    render_shard(cfg, 0, 1, out)
    render_shard(cfg, 0, 1, out, frames=2)  # more frames of the same dataset: fine
    with pytest.raises(UserError, match="another config"):
        render_shard(cfg, 0, 1, out, seed=5)


def test_a_dataset_of_the_old_label_format_is_refused_by_render_and_loader(tmp_path, tiny_config):
    """Format 1 labelled mugs in the plain NOCS frame: neither a re-render nor a loader may mix it in."""
    import json

    from pipelines.data.frames import open_source

    cfg = dataclasses.replace(tiny_config, splits={"val": SplitConfig(frames=1, instances="val")})
    out = tmp_path / "o"
    render_shard(cfg, 0, 1, out)
    open_source(out, "val")  # this version's format loads
    ident = json.loads((out / "dataset.json").read_text())
    (out / "dataset.json").write_text(json.dumps(dict(ident, format="datagen-nocs/1")))
    with pytest.raises(UserError, match="format datagen-nocs/1.*new --out folder"):
        render_shard(cfg, 0, 1, out)
    with pytest.raises(UserError, match="rendered in format datagen-nocs/1.*re-render"):
        open_source(out, "val")
