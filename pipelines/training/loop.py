"""The training loop: Adam with a step or cosine schedule, a checkpoint every epoch, resume, logs, validation.

Schedule: ``schedule.pose_net_lr`` sets each step's learning rate (step or cosine, with a warm-up).

Checkpoints (``<run>/checkpoints/last.pt``, ``pipelines.checkpoints`` says what they hold) are written every
epoch, so that ``--resume`` continues where a run stopped. A non-finite loss stops the run with a clear message
and leaves the last checkpoint untouched.

Time budget (``train.time_budget_min``): the step that reaches it ends the run, its epoch cut short
(checkpointed and validated like any other), so a run takes its budget and not up to an epoch more.
The budget counts earlier invocations' epochs too; a resumed run that has spent it returns at once.

Logs: ``<run>/train_log.csv`` (one row per epoch: losses, lr, time, skipped frames, processes,
quick validation 5°5cm / 10°5cm on a fixed subset of the eval split).

Under torchrun the same loop runs data-parallel (pipelines/training/distributed.py says what a batch means
and what rank 0 alone does); ``train.batch_size`` is the global batch.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from common.configtools import to_dict
from common.errors import UserError
from common.fileio import ensure_dir
from model.registry import build_model
from pipelines.checkpoints import (
    TrainResult,
    checkpoint_categories,
    history_minutes,
    load_weights,
    read_checkpoint,
    save_checkpoint,
)
from pipelines.config import PipelineConfig
from pipelines.data.datasets import TrainDataset, collate, worker_init
from pipelines.data.size_prior import training_size_range
from pipelines.data.sources import train_sources
from pipelines.device import autocast_dtype, resolve_device
from pipelines.run_log import append_log, truncate_log
from pipelines.training import distributed as ddp
from pipelines.training.schedule import pose_net_lr

LOG_FIELDS = ("epoch", "loss", "cd", "cor", "deform", "spar", "ce", "lr", "steps", "seconds", "samples_per_s",
              "skipped", "processes", "val_5deg5cm", "val_10deg5cm", "val_3D50")


def _forward_losses(net, batch, weights, device, amp: torch.dtype | None = None):
    """The losses of one batch; with ``amp`` the network's forward runs under autocast to it, its outputs are
    cast back to fp32 before the losses."""
    from model.losses import total_loss
    from model.outputs import autocast_forward

    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items() if torch.is_tensor(v)}
    out = autocast_forward(net, tuple(batch[k] for k in ("rgb", "points", "choose", "cat_id", "prior")), amp)
    return total_loss(out, batch["prior"], batch["model"], batch["nocs"], weights)


def train(cfg: PipelineConfig, run_dir: str | Path, priors: np.ndarray, resume: bool = False,
          validate=None, progress: bool = True) -> TrainResult:
    """Trains ``cfg.model``; returns the last checkpoint, the epochs done and whether the budget stopped it.

    ``validate(net, epoch, size_range) -> dict`` (optional) scores the quick validation subset (rank 0
    only); ``size_range`` is the training sizes this run stores in its checkpoint (``pipelines.data.size_prior``).
    """
    run_dir = Path(run_dir)
    last = run_dir / "checkpoints" / "last.pt"
    log_path = run_dir / "train_log.csv"
    tc = cfg.train
    if tc.threads:
        torch.set_num_threads(tc.threads)
    d, device = ddp.start(resolve_device(tc.device), tc.batch_size, "train.batch_size")
    main = d.is_main
    progress = progress and main
    if main:
        ensure_dir(run_dir / "checkpoints")
    torch.manual_seed(tc.seed + d.rank)  # dropout (PSP) draws from torch's global generator: other masks per rank
    torch.set_flush_denormal(True)  # sharp softmaxes underflow into subnormals, which are slow on CPU
    net = build_model(cfg.model, seed=tc.seed).to(device)
    amp = autocast_dtype(tc.precision, device)
    opt = torch.optim.Adam(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=tc.lr_step_epochs, gamma=tc.lr_gamma)
    start, history = 0, []
    if resume and last.is_file():
        state = read_checkpoint(last)
        cfg.categories.check_same(checkpoint_categories(state, last), f"checkpoint {last}")
        if state["model_config"] != to_dict(cfg.model):
            raise UserError(f"checkpoint {last} was trained with another model config; "
                            f"use a new --out folder or the same config")
        load_weights(net, state["model"], last)
        opt.load_state_dict(state["optimizer"])  # moves the moments to the parameters' device
        sched.load_state_dict(state["scheduler"])
        if main:
            torch.set_rng_state(state["torch_rng"])
            truncate_log(log_path, state["epoch"] + 1, LOG_FIELDS)
        else:
            torch.manual_seed(tc.seed * 1_000_003 + 1009 * (state["epoch"] + 1) + d.rank)
        start, history = state["epoch"] + 1, list(state["history"])
    elif log_path.is_file() and main:
        log_path.unlink()
    ddp.barrier(d)  # no rank reads a file rank 0 is about to replace
    if start >= tc.epochs:
        return TrainResult(last, start, False)
    model = ddp.wrap(net, d, device)

    sources = train_sources(cfg)
    size_range = training_size_range(sources) if main else None  # into the checkpoint, for the scale check
    n_items = sum(len(s.prefixes) for s in sources)
    length = tc.iters_per_epoch * tc.batch_size if tc.iters_per_epoch else n_items
    cache = None
    if tc.instance_cache:  # rank 0 builds it, the others open it
        from pipelines.data.instance_cache import SensorDraw, ensure_cache

        draw = SensorDraw(cfg.data.noise, tc.seed) if tc.sensor.depth > 0 else None
        if main:
            cache = ensure_cache(sources, cfg.model.img_size, tc.cache_dir, tc.workers, progress, sensor=draw)
        ddp.barrier(d)
        if not main:
            cache = ensure_cache(sources, cfg.model.img_size, tc.cache_dir, build_it=False, sensor=draw)
    ds = TrainDataset(sources, priors, cfg.model.img_size, cfg.model.n_pts, augment=True, seed=tc.seed,
                      length=length, cache=cache, category_weights=tc.category_weights.as_tuple(cfg.categories.names),
                      hidden_mugs_symmetric=tc.hidden_mugs_symmetric, sensor=tc.sensor, noise=cfg.data.noise,
                      backdrop=tc.backdrop)
    # The budget covers earlier invocations too (their epochs' step time, from the checkpoint), so
    # a resumed run stops where an uninterrupted one would, give or take their validation time.
    spent_min = history_minutes(history)
    t_run = time.perf_counter()
    if tc.time_budget_min and spent_min >= tc.time_budget_min:
        return TrainResult(last, start, True)
    names = ("loss", "cd", "cor", "deform", "spar", "ce")
    gstep = int(sum(int(h.get("steps", 0)) for h in history))
    steps_per_epoch = -(-length // tc.batch_size)
    for epoch in range(start, tc.epochs):
        ds.set_epoch(epoch)
        gen = torch.Generator().manual_seed(tc.seed * 100_003 + epoch)
        loader = torch.utils.data.DataLoader(
            ds, batch_sampler=ddp.GlobalBatchSampler(len(ds), tc.batch_size, gen, d), num_workers=tc.workers,
            collate_fn=collate, worker_init_fn=worker_init, persistent_workers=False,
            pin_memory=device.type == "cuda")
        model.train()
        sums = dict.fromkeys(names, 0.0)
        steps = samples = skipped = 0
        t0 = time.perf_counter()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{tc.epochs}", unit="step", disable=not progress, leave=False)
        cut = False  # the budget ran out within this epoch
        for batch in bar:
            skipped += batch["n_skipped"]
            if tc.time_budget_min:
                progress_now = (spent_min + (time.perf_counter() - t_run) / 60) / tc.time_budget_min
            else:
                progress_now = gstep / max(tc.epochs * steps_per_epoch, 1)
            # a batch none of whose frames loaded, on any rank: every rank skips the step; rank 0's clock rules
            skip, progress_now = ddp.max_over_ranks([float("rgb" not in batch), progress_now if main else 0.0],
                                                    d, device)
            if tc.time_budget_min and progress_now >= 1.0 and steps:  # the budget ends at a step, not an epoch
                cut = True
                break
            if skip:
                continue
            for g in opt.param_groups:
                g["lr"] = pose_net_lr(tc, gstep, epoch, progress_now)
            terms = _forward_losses(model, batch, tc.loss, device, amp)
            opt.zero_grad(set_to_none=True)
            terms.total.backward()
            if ddp.any_rank([not bool(torch.isfinite(terms.total))], d, device)[0]:
                raise UserError(f"non-finite loss at epoch {epoch + 1}, step {steps + 1} "
                                f"(cd {terms.cd.item():.3g}, cor {terms.cor.item():.3g}); training stopped, "
                                f"the last good checkpoint is {last if last.is_file() else 'none (first epoch)'}")
            opt.step()
            steps += 1
            gstep += 1
            samples += batch["rgb"].shape[0]
            for k, v in zip(names, terms):
                sums[k] += float(v.detach())
            bar.set_postfix(loss=f"{sums['loss'] / steps:.4f}")
        lr_last = opt.param_groups[0]["lr"]
        sched.step()  # kept for the checkpoint's format; pose_net_lr sets every step's rate
        secs = time.perf_counter() - t0
        *loss_sums, samples, skipped = ddp.all_sum([*sums.values(), samples, skipped], d, device)
        row = {"epoch": epoch, **{k: round(v / max(steps * d.world, 1), 6) for k, v in zip(names, loss_sums)},
               "lr": lr_last, "steps": steps, "seconds": round(secs, 2),
               "samples_per_s": round(samples / max(secs, 1e-9), 2), "skipped": int(skipped),
               "processes": d.world}
        if validate is not None and tc.val_frames and main:
            row.update({f"val_{k}": round(v, 4) for k, v in validate(net, epoch, size_range).items()})
        history.append(row)
        if main:
            save_checkpoint(last, net, opt, sched, epoch, cfg, history, priors, size_range)
            append_log(log_path, row, LOG_FIELDS)
        if progress:
            val = " ".join(f"{k}={row[k]}" for k in row if k.startswith("val_"))
            print(f"epoch {epoch + 1}/{tc.epochs}: loss {row['loss']:.4f} ({steps} steps, {secs:.0f} s, "
                  f"{row['samples_per_s']} samples/s, {int(skipped)} frames skipped) {val}", flush=True)
        used_min = spent_min + (time.perf_counter() - t_run) / 60
        over = cut or (bool(tc.time_budget_min) and used_min >= tc.time_budget_min and epoch + 1 < tc.epochs)
        if ddp.any_rank([over and main], d, device)[0]:  # rank 0's clock decides for all
            if progress:
                where = f"in epoch {epoch + 1}, after {steps} of {steps_per_epoch} steps" if cut else \
                    f"after epoch {epoch + 1}"
                print(f"time budget of {tc.time_budget_min} min reached {where}; stopping", flush=True)
            return TrainResult(last, epoch + 1, True)
    return TrainResult(last, len(history), False)
