"""Shards, workers and resume: the union of the frames is byte-identical, whoever renders them."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import yaml

from common.configtools import to_dict
from datagen import nocs_io
from datagen.shard_plan import owned_frames
from datagen.shard_writer import render_shard


def test_ownership_partitions_the_frames_by_folder():
    for n in (1, 2, 3, 7):
        owned = [owned_frames(95, s, n) for s in range(n)]
        assert sorted(i for o in owned for i in o) == list(range(95))
        for s, o in enumerate(owned):
            assert all((i // 10) % n == s for i in o)


def test_union_of_shards_is_identical_to_one_shard(tiny_config, tiny_dataset, tmp_path, frame_files):
    reference = frame_files(tiny_dataset)
    out = tmp_path / "two"
    render_shard(tiny_config, shard=1, num_shards=2, out=out)
    first = frame_files(out)
    assert first and all(k.split("/")[1] == "00001" for k in first), "shard 1 of 2 writes only folder 00001"
    render_shard(tiny_config, shard=0, num_shards=2, out=out)
    assert frame_files(out) == reference
    for name in ("intrinsics.json", "train_list.txt", "val_list.txt", "dataset.json", "obj_models/train.pkl",
                 "obj_models/val.pkl", "obj_models/mug_meta.pkl"):
        assert (out / name).read_bytes() == (tiny_dataset / name).read_bytes(), name
    m = json.loads((out / "manifests" / "train_shard-0000-of-0002.json").read_text())
    assert (m["frames_owned"], m["num_shards"]) == (10, 2)


def test_workers_render_the_same_bytes(tiny_config, tiny_dataset, tmp_path, frame_files):
    out = tmp_path / "workers"
    manifests = render_shard(tiny_config, shard=0, num_shards=1, out=out, workers=2)
    assert frame_files(out) == frame_files(tiny_dataset)
    assert manifests[0]["workers"] == 2 and manifests[0]["frames_rendered"] == 12


def test_resume_renders_only_incomplete_frames(tiny_config, tiny_dataset, tmp_path, frame_files):
    out = tmp_path / "resume"
    shutil.copytree(tiny_dataset, out)
    folder = out / "train" / "00000"
    (folder / "0003_label.pkl").unlink()  # interrupted before its label: incomplete
    (folder / "0004_coord.png").unlink()  # a file lost: incomplete
    (folder / ".0005_color.png.4242.tmp").write_bytes(b"half a png")  # left by a killed writer
    untouched = folder / "0006_color.png"
    before = untouched.stat().st_mtime_ns
    manifests = render_shard(tiny_config, shard=0, num_shards=1, out=out, split="train")
    m = manifests[0]
    assert (m["frames_rendered"], m["frames_skipped_complete"]) == (2, 10)
    assert untouched.stat().st_mtime_ns == before
    assert not list(folder.glob(".*"))
    assert frame_files(out) == frame_files(tiny_dataset)
    again = render_shard(tiny_config, shard=0, num_shards=1, out=out)
    assert all(x["frames_rendered"] == 0 for x in again)


def test_a_killed_render_resumes_to_the_same_bytes(tiny_config, tiny_dataset, tmp_path, frame_files):
    """SIGKILL mid-run (a real OS kill of the CLI), then resume: no half frame survives."""
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump({"data": to_dict(tiny_config)}))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "datagen.cli", "render", "--config", str(cfg_path), "--shard", "0",
           "--num-shards", "1", "--out", str(out), "--frames", "60", "--split", "train"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and len(list(out.glob("train/*/*_label.pkl"))) < 3:
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done = len(list(out.glob("train/*/*_label.pkl")))
    assert 3 <= done < 60, "killed while rendering"
    render_shard(cfg_path, shard=0, num_shards=1, out=out, frames=12, split="train")
    got = {k: v for k, v in frame_files(out).items() if k.startswith("train/") and int(k.split("/")[1]) <= 1
           and int(k.split("/")[2][:4]) + 10 * int(k.split("/")[1]) < 12}
    ref = {k: v for k, v in frame_files(tiny_dataset).items() if k.startswith("train/")}
    assert got == ref
    for i in range(12):
        assert nocs_io.is_frame_complete(nocs_io.frame_prefix(out, "train", i), (nocs_io.FLOAT_NOCS_FILE,))
