"""The instance cache gives the same training samples as the files, bit for bit, is keyed by what it holds,
survives an interrupted build, and trains the same weights."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from datagen.dataset_config import NoiseConfig
from pipelines.checkpoints import read_checkpoint
from pipelines.config import SensorAugment, load_pipeline_config
from pipelines.data.datasets import TrainDataset
from pipelines.data.instance_cache import SensorDraw, cache_key, ensure_cache
from pipelines.data.prepare import ensure_priors
from pipelines.data.sources import train_sources
from pipelines.training.loop import train
from tests.helpers import write_config


def _setup(tiny_world, **train_section):
    cfg = load_pipeline_config(write_config(tiny_world, model={"img_size": 32, "n_pts": 64},
                                            train={"epochs": 1, "iters_per_epoch": 2, "batch_size": 4,
                                                   "val_frames": 0, "workers": 0, **train_section}))
    priors, _ = ensure_priors(cfg)
    return cfg, priors


def test_cached_samples_equal_the_samples_from_the_files(tiny_world, tmp_path):
    cfg, priors = _setup(tiny_world)
    sources = train_sources(cfg)
    cache = ensure_cache(sources, 32, tmp_path / "cache", progress=False)
    assert cache.info["frames"] == 12 and cache.info["instances"] > 12
    weighted = (1.0, 0.5, 3.0, 1.0, 2.0, 2.0)
    taken = {}
    for length, weights in ((None, None), (40, None), (40, weighted)):  # a pass, random frames, by category
        sym = length is None  # hidden-handle mugs symmetric: the cache holds the handle's visibility too
        plain = TrainDataset(sources, priors, 32, 64, seed=3, length=length, category_weights=weights,
                             hidden_mugs_symmetric=sym)
        cached = TrainDataset(sources, priors, 32, 64, seed=3, length=length, cache=cache,
                              category_weights=weights, hidden_mugs_symmetric=sym)
        for epoch in (0, 1):
            plain.set_epoch(epoch)
            cached.set_epoch(epoch)
            for i in range(len(plain)):
                a, b = plain[i], cached[i]
                assert (a is None) == (b is None)
                if a is not None:
                    taken.setdefault(weights, []).append(int(a["cat_id"]))
                    assert a.keys() == b.keys()
                    for k in a:
                        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # the weights reach the draw: the same seeds take other instances (the last 80 samples of each setting)
    assert taken[weighted] != taken[None][-len(taken[weighted]):]


def test_sensor_samples_from_the_cache_equal_the_ones_made_from_the_files(tiny_world, tmp_path):
    cfg, priors = _setup(tiny_world)
    sources = train_sources(cfg)
    draw = SensorDraw(NoiseConfig(), seed=3)
    cache = ensure_cache(sources, 32, tmp_path / "cache", progress=False, sensor=draw)
    assert cache.info["sensor"] and cache.folder.name != f"instances-{cache_key(sources, 32)}"
    sensor = SensorAugment(depth=0.5, colour=0.5)
    plain = TrainDataset(sources, priors, 32, 64, seed=3, length=40, sensor=sensor, noise=draw.noise, backdrop=0.5)
    cached = TrainDataset(sources, priors, 32, 64, seed=3, length=40, cache=cache, sensor=sensor, noise=draw.noise,
                          backdrop=0.5)
    clean = TrainDataset(sources, priors, 32, 64, seed=3, length=40, cache=cache)
    differ = 0
    for i in range(40):
        a, b, c = plain[i], cached[i], clean[i]
        assert (a is None) == (b is None)
        if a is not None:
            for k in a:
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
            differ += not np.array_equal(a["points"], c["points"])
    assert 5 <= differ <= 40, "about half the samples take the sensor's depth or colour"
    with pytest.raises(ValueError, match="no sensor depth"):
        TrainDataset(sources, priors, 32, 64, cache=ensure_cache(sources, 32, tmp_path / "cache", progress=False),
                     sensor=sensor, noise=draw.noise)


def test_the_key_follows_the_frames_and_the_crop_size(tiny_world, tmp_path):
    cfg, _ = _setup(tiny_world)
    sources = train_sources(cfg)
    key = cache_key(sources, 32)
    assert cache_key(sources, 64) != key and cache_key(sources, 32) == key
    label = sources[0].root / f"{sources[0].prefixes[0]}_label.pkl"
    st = label.stat()
    os.utime(label, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    try:
        assert cache_key(sources, 32) != key  # a re-written frame: another cache
    finally:
        os.utime(label, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_an_interrupted_build_is_not_taken_for_a_cache(tiny_world, tmp_path):
    cfg, _ = _setup(tiny_world)
    sources = train_sources(cfg)
    folder = tmp_path / "cache" / f"instances-{cache_key(sources, 32)}"
    dead = tmp_path / "cache" / f".{folder.name}.999999999.tmp"  # a build whose process is gone
    dead.mkdir(parents=True)
    (dead / "frames.npy").write_bytes(b"half")
    cache = ensure_cache(sources, 32, tmp_path / "cache", progress=False)
    assert cache.folder == folder and (folder / "info.json").is_file() and not dead.exists()
    assert not list((tmp_path / "cache").glob(".*.tmp"))


def test_training_on_the_cache_gives_the_same_weights(tiny_world, tmp_path):
    cfg, priors = _setup(tiny_world)
    cached_cfg, _ = _setup(tiny_world, instance_cache=True, cache_dir=str(tmp_path / "cache"))
    train(cfg, tmp_path / "plain", priors, progress=False)
    train(cached_cfg, tmp_path / "cached", priors, progress=False)
    assert list((tmp_path / "cache").glob("instances-*/info.json"))
    a = read_checkpoint(tmp_path / "plain" / "checkpoints" / "last.pt")["model"]
    b = read_checkpoint(tmp_path / "cached" / "checkpoints" / "last.pt")["model"]
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=1e-6, msg=k)  # as resume: float-level only
