"""Training the detector: the pose network's machinery (time budget, a checkpoint every epoch,
resume, CSV log, progress bar, stop on a non-finite loss), with Mask R-CNN's losses.

Schedule: linear warm-up over ``warmup_iters`` steps from lr / 1000, then lr * gamma ** (epoch //
lr_step_epochs). Precision: bfloat16 autocast inside the network's blocks where the hardware has it
(``precision: auto``; model.use_autocast says which and why), weights and optimiser in fp32.

Under torchrun it runs data-parallel as the pose network does (pipelines/training/distributed.py):
``detector.batch_size`` is the global batch, rank 0 alone writes; the gradient is the mean of the
ranks' (Mask R-CNN's losses are means over each batch's sampled anchors and RoIs).

Files: ``<run>/checkpoints/detector_last.pt`` (model, optimiser, step, epoch, RNG, history and the
resolved config; written atomically) and ``<run>/detector_log.csv`` (one row per epoch).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import torch
from tqdm import tqdm

from common.configtools import to_dict
from common.errors import UserError
from common.fileio import atomic_write, ensure_dir
from datagen.categories import CategorySet
from pipelines.checkpoints import TrainResult
from pipelines.config import DetectorConfig, PipelineConfig
from pipelines.data.datasets import worker_init
from pipelines.data.sources import train_sources
from pipelines.detection.checkpoint import ARCH_KEYS, read_detector_checkpoint
from pipelines.detection.data import DetectionDataset, check_frames, collate
from pipelines.detection.model import build_detector, use_autocast
from pipelines.detection.schedule import detector_lr
from pipelines.device import autocast_dtype, resolve_device
from pipelines.run_log import append_log, truncate_log
from pipelines.training import distributed as ddp

LOSSES = ("loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg")
LOG_FIELDS = ("epoch", "loss", *LOSSES, "lr", "steps", "seconds", "images_per_s", "skipped", "processes")
CHECKPOINT_NAME = "detector_last.pt"


def checkpoint_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / "checkpoints" / CHECKPOINT_NAME


def _optimizer(net: torch.nn.Module, dc: DetectorConfig) -> torch.optim.Optimizer:
    params = [p for p in net.parameters() if p.requires_grad]
    if dc.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=dc.lr, weight_decay=dc.weight_decay)
    return torch.optim.SGD(params, lr=dc.lr, momentum=dc.momentum, weight_decay=dc.weight_decay)


def load_detector(path: str | Path, expect: DetectorConfig | None = None, categories: CategorySet | None = None
                  ) -> tuple[torch.nn.Module, DetectorConfig, dict]:
    """The detector of a checkpoint, in eval mode, with its config and state; UserError when the file is
    not a detector checkpoint, was trained for other categories than ``categories``, or has another
    architecture than ``expect``."""
    state, dc = read_detector_checkpoint(path, expect, categories)
    if dc.kind != "maskrcnn":
        raise UserError(f"detector checkpoint {path} holds a {dc.kind} detector, not a Mask R-CNN (open_detector)")
    # the checkpoint holds every weight: the weights file it started from is not needed (nor read) again
    net = build_detector(dataclasses.replace(dc, norm=dc.resolved_norm), load_weights=False,
                         num_classes=int(state["num_classes"]))
    try:
        net.load_state_dict(state["model"])
    except RuntimeError as e:
        raise UserError(f"detector checkpoint {path} does not fit its own config ({str(e).splitlines()[0]})") from None
    return net.eval(), dc, state


class MaskRCNNDetector:
    """A trained Mask R-CNN behind the detectors' interface (``detect``; depth.DepthDetector is the other)."""

    needs_depth = False

    def __init__(self, net: torch.nn.Module, dc: DetectorConfig):
        self.net, self.dc = net.eval(), dc
        net.roi_heads.detections_per_img = dc.max_detections

    def to(self, device) -> MaskRCNNDetector:
        self.net = self.net.to(device)
        return self

    @property
    def name(self) -> str:
        return f"Mask R-CNN {self.dc.backbone}-FPN, {self.dc.width} x {self.dc.height}"

    def detect(self, rgbs: list, depths: list, K, prefixes: list[str]) -> list:
        from pipelines.detection.infer import detect_images

        return detect_images(self.net, self.dc, rgbs, prefixes)


def open_detector(path: str | Path, expect: DetectorConfig | None = None, thresholds: DetectorConfig | None = None,
                  categories: CategorySet | None = None):
    """The detector of a checkpoint, of either kind, ready to ``detect``; with its state.

    thresholds: the config whose min_score, max_detections, precision and device apply (default: the checkpoint's).
    categories: the set the detector must have been trained for (checked when given).
    """
    state, dc = read_detector_checkpoint(path, expect, categories)
    use = dataclasses.replace(thresholds, **{k: getattr(dc, k) for k in ARCH_KEYS[dc.kind] if k != "resolved_norm"}) \
        if thresholds is not None else dc
    if dc.kind == "depth":
        from pipelines.detection.depth_detector import build_depth_detector

        return build_depth_detector(state, use, path), state
    net, _, _ = load_detector(path, expect, categories)
    return MaskRCNNDetector(net, use), state


def train_detector(cfg: PipelineConfig, run_dir: str | Path, resume: bool = True, progress: bool = True) -> TrainResult:
    """Trains ``cfg.detector`` on the config's training frames; returns the checkpoint, epochs and budget stop."""
    dc = cfg.detector
    if dc is None:
        raise UserError("the config has no detector: section")
    run_dir = Path(run_dir)
    last = checkpoint_path(run_dir)
    log_path = run_dir / "detector_log.csv"
    if dc.threads:
        torch.set_num_threads(dc.threads)
    if dc.kind == "depth":
        if int(os.environ.get("WORLD_SIZE", "1")) > 1:
            raise UserError("detector.kind depth trains in one process (its classifier takes a minute); "
                            "run pipeline train-detector without torchrun")
        from pipelines.detection.depth_detector import train_depth_detector

        return train_depth_detector(cfg, run_dir, train_sources(cfg), last, log_path, resume, progress)
    d, device = ddp.start(resolve_device(dc.device), dc.batch_size, "detector.batch_size")
    main = d.is_main
    progress = progress and main
    if main:
        ensure_dir(run_dir / "checkpoints")
    amp = autocast_dtype(dc.precision, device)
    torch.manual_seed(dc.seed)  # torchvision's initialisers draw from the global generator (DDP: rank 0's win)
    resuming = resume and last.is_file()
    if resuming:
        state = read_detector_checkpoint(last, expect=dc, categories=cfg.categories)[0]
        if bool(state["model_config"].get("weights")) != bool(dc.weights):
            raise UserError(f"detector checkpoint {last} was trained {'from' if dc.weights == '' else 'without'} a "
                            f"weights file and the config says otherwise (detector.weights); use a new --out folder")
    # resumed: the checkpoint holds every tensor, the weights file is not read again
    num_classes = len(cfg.categories) + 1
    net = use_autocast(build_detector(dc, load_weights=not resuming, num_classes=num_classes).to(device), amp,
                       device.type)
    opt = _optimizer(net, dc)
    start, step, history = 0, 0, []
    if resuming:
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        start, step, history = state["epoch"] + 1, int(state["step"]), list(state["history"])
        if main:
            truncate_log(log_path, start, LOG_FIELDS)
    elif log_path.is_file() and main:
        log_path.unlink()
    ddp.barrier(d)
    if start >= dc.epochs:
        return TrainResult(last, start, False)
    # some heads get no gradient in a step without positives: DDP must look for the unused parameters
    model = ddp.wrap(net, d, device, find_unused_parameters=True)

    sources = train_sources(cfg)
    for s in {id(s): s for s in sources}.values():  # a weighted source is listed several times
        check_frames(s, "detector training")
    n_items = sum(len(s.prefixes) for s in sources)
    length = dc.iters_per_epoch * dc.batch_size if dc.iters_per_epoch else n_items
    ds = DetectionDataset(sources, dc, seed=dc.seed, length=length)
    total = dc.epochs * max(1, length // dc.batch_size)
    spent_min = sum(float(h.get("seconds", 0.0)) for h in history) / 60
    if dc.time_budget_min and spent_min >= dc.time_budget_min:
        return TrainResult(last, start, True)
    t_run = time.perf_counter()
    for epoch in range(start, dc.epochs):
        ds.set_epoch(epoch)
        gen = torch.Generator().manual_seed(dc.seed * 100_003 + epoch)
        loader = torch.utils.data.DataLoader(
            ds, batch_sampler=ddp.GlobalBatchSampler(len(ds), dc.batch_size, gen, d), num_workers=dc.workers,
            collate_fn=collate, worker_init_fn=worker_init, persistent_workers=False)
        model.train()
        sums = dict.fromkeys(("loss", *LOSSES), 0.0)
        steps = images = skipped = 0
        t0 = time.perf_counter()
        bar = tqdm(loader, desc=f"detector epoch {epoch + 1}/{dc.epochs}", unit="step", disable=not progress,
                   leave=False)
        cut = False  # the budget ran out within this epoch
        for imgs, targets, n_bad in bar:
            skipped += n_bad
            spent = bool(dc.time_budget_min) and spent_min + (time.perf_counter() - t_run) / 60 >= dc.time_budget_min
            no_image, spent = ddp.any_rank([not imgs, spent and main], d, device)  # rank 0's clock decides for all
            if spent and steps:  # the budget ends at a step, not an epoch
                cut = True
                break
            if no_image:  # every rank skips a step some rank has no image for
                continue
            lr = detector_lr(dc, step, epoch, total)
            for g in opt.param_groups:
                g["lr"] = lr
            imgs = [i.to(device, non_blocking=True) for i in imgs]
            targets = [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets]
            parts = model(imgs, targets)
            loss = sum(parts.values())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if ddp.any_rank([not bool(torch.isfinite(loss))], d, device)[0]:
                raise UserError(f"detector: non-finite loss at epoch {epoch + 1}, step {steps + 1} ("
                                + ", ".join(f"{k} {v.item():.3g}" for k, v in parts.items())
                                + f"); training stopped, the last good checkpoint is "
                                f"{last if last.is_file() else 'none (first epoch)'}")
            opt.step()
            step += 1
            steps += 1
            images += len(imgs)
            sums["loss"] += float(loss.detach())
            for k in LOSSES:
                sums[k] += float(parts[k].detach()) if k in parts else 0.0
            bar.set_postfix(loss=f"{sums['loss'] / steps:.3f}")
        secs = time.perf_counter() - t0
        *loss_sums, images, skipped = ddp.all_sum([*sums.values(), images, skipped], d, device)
        row = {"epoch": epoch, **{k: round(v / max(steps * d.world, 1), 5) for k, v in zip(sums, loss_sums)},
               "lr": round(detector_lr(dc, max(step - 1, 0), epoch, total), 8), "steps": steps,
               "seconds": round(secs, 2),
               "images_per_s": round(images / max(secs, 1e-9), 3), "skipped": int(skipped), "processes": d.world}
        history.append(row)
        if main:
            state = {"version": 1, "kind": "detector", "epoch": epoch, "step": step, "num_classes": num_classes,
                     "categories": cfg.categories.describe(), "config": to_dict(cfg), "model_config": to_dict(dc),
                     "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
                     "optimizer": opt.state_dict(), "torch_rng": torch.get_rng_state(), "history": history}
            atomic_write(last, lambda p, state=state: torch.save(state, p))
            append_log(log_path, row, LOG_FIELDS)
        if progress:
            print(f"detector epoch {epoch + 1}/{dc.epochs}: loss {row['loss']:.4f} (mask {row['loss_mask']:.3f}, "
                  f"{steps} steps, {secs:.0f} s, {row['images_per_s']} images/s, {int(skipped)} frames skipped)",
                  flush=True)
        used_min = spent_min + (time.perf_counter() - t_run) / 60
        over = cut or (bool(dc.time_budget_min) and used_min >= dc.time_budget_min and epoch + 1 < dc.epochs)
        if ddp.any_rank([over and main], d, device)[0]:
            if progress:
                where = f"in epoch {epoch + 1}, after {steps} steps" if cut else f"after epoch {epoch + 1}"
                print(f"detector: time budget of {dc.time_budget_min} min reached {where}; stopping", flush=True)
            return TrainResult(last, epoch + 1, True)
    return TrainResult(last, len(history), False)
