"""CAMERA-style compositing over user images, and depth-sensor noise on the written depth."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from datagen import nocs_io
from datagen.dataset_config import BackgroundConfig, NoiseConfig, SplitConfig
from datagen.shard_writer import render_shard


def test_compositing_over_background_images(tiny_config, tmp_path):
    h, w = tiny_config.camera.height, tiny_config.camera.width
    folder = tmp_path / "bg"
    folder.mkdir()
    rng = np.random.default_rng(0)
    images = {}
    for name in ("kitchen.png", "office.png"):
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / name), img[:, :, ::-1])
        images[name] = img
    depth = rng.integers(500, 3000, (h, w)).astype(np.uint16)
    cv2.imwrite(str(folder / "office_depth.png"), depth)
    (folder / "notes.txt").write_text("not an image")
    cfg = dataclasses.replace(tiny_config, splits={"train": SplitConfig(frames=4)},
                              background=BackgroundConfig(mode="images", images=str(folder)),
                              scene=dataclasses.replace(tiny_config.scene, frames_per_layout=1))
    out = tmp_path / "composited"
    render_shard(cfg, shard=0, num_shards=1, out=out)
    used = set()
    for i in range(4):
        f = nocs_io.load_frame(nocs_io.frame_prefix(out, "train", i))
        name = f.gt_info["background"]
        used.add(name)
        assert f.gt_info["support"] == "plane"
        bg = f.mask == 255
        assert bg.mean() > 0.5 and (~bg).sum() > 100
        assert np.array_equal(f.color[bg], images[name][bg])
        if name == "office.png":
            assert np.array_equal(f.depth_mm[bg], depth[bg]), "depth composed from the image's depth"
        else:
            assert np.all(f.depth_mm[bg] == 0), "no depth given: no reading off the objects"
        assert np.all(f.depth_mm[~bg] > 0)
        assert f.label["instance_ids"]
    assert used <= set(images)


def test_noise_changes_the_written_depth_only(tiny_config, tiny_dataset, tmp_path):
    cfg = dataclasses.replace(tiny_config, splits={"train": SplitConfig(frames=3)},
                              noise=NoiseConfig(enabled=True, keep_clean_depth=True))
    out = tmp_path / "noisy"
    render_shard(cfg, shard=0, num_shards=1, out=out)
    for i in range(3):
        p, ref = nocs_io.frame_prefix(out, "train", i), nocs_io.frame_prefix(tiny_dataset, "train", i)
        for suffix in ("color.png", "mask.png", "coord.png"):
            assert open(f"{p}_{suffix}", "rb").read() == open(f"{ref}_{suffix}", "rb").read(), suffix
        clean = nocs_io.read_depth(f"{p}_depth_clean.png")
        assert np.array_equal(clean, nocs_io.read_depth(f"{ref}_depth.png"))
        noisy = nocs_io.read_depth(f"{p}_depth.png")
        both = (noisy > 0) & (clean > 0)
        assert (noisy == 0).sum() > (clean == 0).sum(), "dropout and missing readings"
        diff = np.abs(noisy[both].astype(np.int64) - clean[both])
        assert diff.mean() > 0.5 and np.median(diff) < 30
        a, b = nocs_io.read_label(f"{p}_label.pkl"), nocs_io.read_label(f"{ref}_label.pkl")
        common = sorted(set(a["instance_ids"]) & set(b["instance_ids"]))
        assert common
        for iid in common:
            ka, kb = a["instance_ids"].index(iid), b["instance_ids"].index(iid)
            assert np.array_equal(a["rotations"][ka], b["rotations"][kb])
            assert np.array_equal(a["translations"][ka], b["translations"][kb])
            assert np.array_equal(a["bboxes"][ka], b["bboxes"][kb])
