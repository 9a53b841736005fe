"""Training under torchrun: two gloo processes on this CPU follow the one-process run with the same global
batch, resume, write their files from rank 0 only, and fail as one job with one clear line."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import pytest
import torch

from common.errors import UserError
from pipelines.checkpoints import read_checkpoint
from pipelines.config import load_pipeline_config
from pipelines.data.prepare import ensure_priors
from pipelines.training import distributed as ddp
from pipelines.training.loop import train
from tests.helpers import write_config


def torchrun(nproc: int, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
           "-m", "pipelines.cli", *args]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


def files_under(folder) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def test_global_batch_sampler_splits_each_batch_and_the_union_is_the_single_epoch():
    def batches(world, rank, n=22, batch=4):
        return list(ddp.GlobalBatchSampler(n, batch, torch.Generator().manual_seed(5), ddp.Dist(rank, world, rank)))

    single = batches(1, 0)
    assert single == [list(b) for b in torch.utils.data.BatchSampler(
        torch.utils.data.RandomSampler(range(22), generator=torch.Generator().manual_seed(5)), 4, False)]
    r0, r1 = batches(2, 0), batches(2, 1)
    assert len(r0) == len(r1) == 5 and len(single) == 6  # the last partial batch is dropped with 2 processes
    for b, (a, c) in enumerate(zip(r0, r1)):
        assert a + c == single[b] and len(a) == len(c) == 2
    with pytest.raises(UserError, match="multiple of the number of processes"):
        ddp.GlobalBatchSampler(22, 5, torch.Generator(), ddp.Dist(0, 2, 0))


def test_the_global_batch_gradient_is_the_mean_of_the_ranks_gradients(tiny_world):
    """What DDP's gradient averaging relies on: the pose losses are means over samples, with no coupling
    between the samples of a batch (6D-ViT normalises per sample), so the gradient of a batch of 4 is the
    mean of the gradients of its halves."""
    from pipelines.data.datasets import TrainDataset, collate
    from pipelines.data.sources import train_sources
    from pipelines.training.loop import _forward_losses

    cfg = load_pipeline_config(write_config(tiny_world, model={"img_size": 32, "n_pts": 64}))
    priors, _ = ensure_priors(cfg)
    ds = TrainDataset(train_sources(cfg), priors, 32, 64, seed=0, length=8)
    batch = collate([ds[i] for i in range(4)])

    def grads(part: slice):
        from model.registry import build_model

        net = build_model(cfg.model, seed=0).train()
        sub = {k: v[part] for k, v in batch.items() if torch.is_tensor(v)}
        _forward_losses(net, sub, cfg.train.loss, torch.device("cpu")).total.backward()
        return {n: p.grad for n, p in net.named_parameters()}

    whole, first, second = grads(slice(0, 4)), grads(slice(0, 2)), grads(slice(2, 4))
    # float32 round-off is relative to the gradients' scale, not to each element: a bias before a
    # normalisation has a zero gradient in exact arithmetic and only round-off (~1e-9 on some CPUs) in float32
    atol = 1e-6 * max(float(g.abs().max()) for g in whole.values())
    for k, g in whole.items():
        torch.testing.assert_close((first[k] + second[k]) / 2, g, rtol=1e-3, atol=atol, msg=k)


def test_two_processes_equal_one_with_the_same_global_batch_and_resume(tiny_world, tmp_path):
    overrides = dict(model={"img_size": 32, "n_pts": 64},
                     train={"epochs": 2, "iters_per_epoch": 2, "batch_size": 4, "val_frames": 2, "workers": 0})
    cfg_path = write_config(tiny_world, **overrides)
    cfg = load_pipeline_config(cfg_path)
    priors, _ = ensure_priors(cfg)
    one = tmp_path / "ddp_one"
    train(load_pipeline_config(cfg_path, ["train.epochs=1"]), one, priors, progress=False)
    one_epoch1 = read_checkpoint(one / "checkpoints" / "last.pt")["model"]
    train(cfg, one, priors, resume=True, progress=False)

    two = tmp_path / "ddp_two"
    proc = torchrun(2, "train", "--config", str(cfg_path), "--out", str(two), "--set", "train.epochs=1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("trained 1 epochs") == 1 and "(2 processes)" in proc.stdout  # rank 0 prints
    two_epoch1 = read_checkpoint(two / "checkpoints" / "last.pt")["model"]
    proc = torchrun(2, "train", "--config", str(cfg_path), "--out", str(two), "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]

    a, b = read_checkpoint(one / "checkpoints" / "last.pt"), read_checkpoint(two / "checkpoints" / "last.pt")
    assert a["epoch"] == b["epoch"] == 1
    # The gradients are the same (test_the_global_batch_gradient_is_the_mean_of_the_ranks_gradients), but Adam
    # divides each by its running RMS: where a gradient is float noise (1e-10, e.g. a bias in front of a norm) its
    # step is +-lr in either run. So the weights agree tensor by tensor in norm (measured: at most 3 % of the
    # update, 0.25 % on average), not element by element, and the losses of each epoch agree to 1e-5.
    from model.registry import build_model

    init = build_model(cfg.model, seed=cfg.train.seed).state_dict()
    for ref, got in ((one_epoch1, two_epoch1), (a["model"], b["model"])):
        rel = []
        for k, w in ref.items():
            if w.is_floating_point() and float((w - init[k]).norm()) > 0:
                rel.append(float((got[k] - w).norm() / (w - init[k]).norm()))
        assert max(rel) < 0.1 and sum(rel) / len(rel) < 0.01, (max(rel), sum(rel) / len(rel))
    # rank 0 alone wrote: the same files as one process, one log row per epoch, the global samples
    assert files_under(one) == {"checkpoints/last.pt", "train_log.csv"}
    assert files_under(two) == files_under(one) | {"config.yaml"}  # the CLI writes the resolved config too
    rows = list(csv.DictReader((two / "train_log.csv").open()))
    assert [r["epoch"] for r in rows] == ["0", "1"] and {r["processes"] for r in rows} == {"2"}
    assert all(r["steps"] == "2" and r["val_3D50"] != "" for r in rows)
    ref_rows = list(csv.DictReader((one / "train_log.csv").open()))
    for r, q in zip(rows, ref_rows):
        assert abs(float(r["loss"]) - float(q["loss"])) < 1e-4 * max(1.0, abs(float(q["loss"])))


def test_a_failing_rank_fails_the_job_with_one_line(tiny_world, tmp_path):
    cfg_path = write_config(tiny_world, model={"img_size": 32, "n_pts": 64},
                            train={"epochs": 1, "iters_per_epoch": 1, "batch_size": 3, "val_frames": 0, "workers": 0})
    proc = torchrun(2, "train", "--config", str(cfg_path), "--out", str(tmp_path / "ddp_bad"))
    assert proc.returncode != 0
    assert "error: train.batch_size (3) is the global batch and must be a multiple of the number of processes (2)" \
        in proc.stderr
    assert not (tmp_path / "ddp_bad" / "checkpoints" / "last.pt").exists()


def test_the_detector_trains_under_torchrun(tiny_world, tmp_path):
    cfg_path = write_config(tiny_world, detector={"epochs": 1, "iters_per_epoch": 2, "batch_size": 2})
    out = tmp_path / "ddp_detector"
    proc = torchrun(2, "train-detector", "--config", str(cfg_path), "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("trained the detector 1 epochs") == 1
    assert files_under(out) == {"config.yaml", "checkpoints/detector_last.pt", "detector_log.csv"}
    rows = list(csv.DictReader((out / "detector_log.csv").open()))
    assert len(rows) == 1 and rows[0]["processes"] == "2" and rows[0]["steps"] == "2"
    from pipelines.detection.train import load_detector

    net, dc, _ = load_detector(out / "checkpoints" / "detector_last.pt")  # a plain checkpoint: no DDP prefix
    assert dc.batch_size == 2 and not net.training
