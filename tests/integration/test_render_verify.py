"""Scheduler shards and `datagen verify`: --shard auto renders what explicit shards render, verify finds
missing and damaged frames by shard, and its checksum does not depend on the number of shards."""

from __future__ import annotations

import shutil

import pytest
import yaml

from common.configtools import to_dict
from datagen import cli as datagen_cli
from datagen.shard_writer import render_shard
from datagen.verify import png_problem, verify_dataset


@pytest.fixture()
def cfg_file(tiny_config, tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump({"data": to_dict(tiny_config)}))
    return path


def _clear_scheduler_env(monkeypatch):
    for k in ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_MAX",
              "JOB_COMPLETION_INDEX"):
        monkeypatch.delenv(k, raising=False)


def test_shard_auto_renders_what_explicit_shards_render(cfg_file, tiny_dataset, tmp_path, frame_files, monkeypatch):
    reference = frame_files(tiny_dataset)
    _clear_scheduler_env(monkeypatch)
    for task in range(2):  # a Slurm array --array=0-1
        monkeypatch.setenv("SLURM_ARRAY_TASK_ID", str(task))
        monkeypatch.setenv("SLURM_ARRAY_TASK_COUNT", "2")
        assert datagen_cli.main(["render", "--config", str(cfg_file), "--shard", "auto",
                                 "--out", str(tmp_path / "slurm")]) == 0
    _clear_scheduler_env(monkeypatch)
    for index in range(2):  # a Kubernetes Indexed Job with completions: 2
        monkeypatch.setenv("JOB_COMPLETION_INDEX", str(index))
        assert datagen_cli.main(["render", "--config", str(cfg_file), "--shard", "auto", "--num-shards", "2",
                                 "--out", str(tmp_path / "k8s")]) == 0
    assert frame_files(tmp_path / "slurm") == reference
    assert frame_files(tmp_path / "k8s") == reference
    assert (tmp_path / "slurm" / "manifests" / "train_shard-0001-of-0002.json").is_file()


def test_shard_auto_without_a_scheduler_is_one_line(cfg_file, tmp_path, monkeypatch, capsys):
    _clear_scheduler_env(monkeypatch)
    assert datagen_cli.main(["render", "--config", str(cfg_file), "--shard", "auto", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --shard auto needs") and "\n" not in err
    assert not (tmp_path / "x").exists()


def test_checksum_is_the_same_for_one_and_three_shards(tiny_config, tiny_dataset, tmp_path):
    out = tmp_path / "three"
    for s in range(3):
        render_shard(tiny_config, shard=s, num_shards=3, out=out)
    one, three = verify_dataset(tiny_config, tiny_dataset), verify_dataset(tiny_config, out)
    assert one.ok and three.ok, (one.text(), three.text())
    assert three.num_shards == 3 and one.num_shards == 1  # read from the manifests
    assert one.checksum == three.checksum and len(one.checksum) == 64
    assert [(s.split, s.complete, s.expected) for s in one.splits] == [("train", 12, 12), ("val", 3, 3)]


def test_verify_finds_a_deleted_frame_and_a_truncated_png(tiny_config, tiny_dataset, cfg_file, tmp_path, capsys):
    out = tmp_path / "damaged"
    shutil.copytree(tiny_dataset, out)
    good = verify_dataset(tiny_config, out).checksum
    for p in out.glob("train/00001/0001_*"):  # frame 11: folder 1, shard 1 of 2
        p.unlink()
    png = out / "val" / "00000" / "0002_depth.png"  # frame 2 of val: shard 0
    png.write_bytes(png.read_bytes()[:-100])
    rep = verify_dataset(tiny_config, out, num_shards=2)
    assert not rep.ok and rep.checksum is None
    train, val = rep.splits
    assert (train.complete, train.missing, train.incomplete) == (11, [11], {})
    assert val.missing == [] and list(val.incomplete) == [2] and "truncated" in val.incomplete[2]
    assert train.bad_shards(2) == [1] and val.bad_shards(2) == [0] and rep.bad_shards() == [0, 1]
    assert datagen_cli.main(["verify", "--config", str(cfg_file), "--out", str(out), "--num-shards", "2"]) == 1
    text = capsys.readouterr().out
    assert "INCOMPLETE" in text and "train/00001/0001 (missing)" in text and "re-run shards 0, 1 of 2" in text
    # a render skips frames whose files exist: --remove-incomplete deletes the damaged frame's, then
    # re-running the named shards makes the dataset whole again, with the same checksum
    assert datagen_cli.main(["verify", "--config", str(cfg_file), "--out", str(out), "--remove-incomplete"]) == 1
    assert "removed the files of 1 incomplete frames" in capsys.readouterr().out and not png.exists()
    assert (out / "val" / "00000" / "0001_depth.png").is_file()  # complete frames are kept
    for shard in rep.bad_shards():
        render_shard(tiny_config, shard=shard, num_shards=2, out=out)
    assert verify_dataset(tiny_config, out).checksum == good


def test_verify_a_folder_of_another_config(tiny_config, tiny_dataset, tmp_path):
    import dataclasses

    other = dataclasses.replace(tiny_config, seed=7)
    rep = verify_dataset(other, tiny_dataset)
    assert not rep.ok and any("content hash" in p for p in rep.shared_problems)


def test_png_problem():
    import cv2
    import numpy as np

    data = cv2.imencode(".png", np.arange(300, dtype=np.uint8).reshape(10, 30))[1].tobytes()
    assert png_problem(data) is None
    assert "truncated" in png_problem(data[:-5])
    flipped = bytearray(data)
    flipped[60] ^= 0xFF
    assert "CRC" in png_problem(bytes(flipped))
    assert "signature" in png_problem(b"GIF89a" + data[6:])
