"""The training loop: Adam with a step or cosine schedule, a checkpoint every epoch, resume, logs, validation.

Schedule: ``schedule.lr_at`` sets each step's learning rate (step or cosine, with a warm-up).

Checkpoints (``<run>/checkpoints/last.pt``) hold the model, optimiser and scheduler states, the
RNG states, the epoch and the resolved config, so that ``--resume`` continues where a run
stopped and ``load_model`` rebuilds the network from the file alone. They are written to a
temporary name and renamed, so an interrupted write never replaces the last good one. A
non-finite loss stops the run with a clear message and leaves that checkpoint untouched.

Time budget (``train.time_budget_min``): the step that reaches it ends the run, its epoch cut short
(checkpointed and validated like any other), so a run takes its budget and not up to an epoch more.
The budget counts earlier invocations' epochs too; a resumed run that has spent it returns at once.

Logs: ``<run>/train_log.csv`` (one row per epoch: losses, lr, time, skipped frames, processes,
quick validation 5°5cm / 10°5cm on a fixed subset of the eval split).

Under torchrun the same loop runs data-parallel (pipelines/training/distributed.py says what a batch means
and what rank 0 alone does); ``train.batch_size`` is the global batch.
"""

from __future__ import annotations

import csv
import pickle
import re
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from common.configtools import from_dict, to_dict
from common.errors import UserError
from common.fileio import atomic_write, atomic_write_text, ensure_dir
from datagen.categories import CategorySet
from model.registry import ModelConfig, build_model
from pipelines.config import PipelineConfig, SourceConfig
from pipelines.data.datasets import TrainDataset, collate, worker_init
from pipelines.data.frames import FrameSource, open_source
from pipelines.pose.size_prior import training_size_range
from pipelines.training import distributed as ddp
from pipelines.training.schedule import lr_at

CHECKPOINT_VERSION = 1
LOG_FIELDS = ("epoch", "loss", "cd", "cor", "deform", "spar", "ce", "lr", "steps", "seconds", "samples_per_s",
              "skipped", "processes", "val_5deg5cm", "val_10deg5cm", "val_3D50")


class TrainResult(NamedTuple):
    checkpoint: Path
    epochs: int
    stopped_by_budget: bool


def resolve_source(src: SourceConfig, cfg: PipelineConfig) -> FrameSource:
    """The frames of ``src``; a dataset rendered with another category set than the config's is one clear line."""
    root = src.root or str(cfg.dataset_root)
    source = open_source(root, src.split, src.kind)
    cfg.categories.check_same(source.categories, f"the dataset {root}")
    return source


def checkpoint_categories(state: dict, path) -> CategorySet:
    """The category set a checkpoint was trained for (one from before sets were recorded: the NOCS six)."""
    return CategorySet.from_description(state.get("categories"), f"checkpoint {path}: categories")


def train_sources(cfg: PipelineConfig) -> list[FrameSource]:
    srcs = cfg.train.sources or (SourceConfig(kind="synthetic", split="train"),)
    out = []
    for s in srcs:
        out += [resolve_source(s, cfg)] * s.weight  # weights by repetition: a 3 : 1 mix is 3 copies
    return out


# ---------------------------------------------------------------------------------------------
# Checkpoints


def priors_sha(priors: np.ndarray) -> str:
    """A short hash of the prior points: a checkpoint is tied to them (the assignment head has one
    output channel per prior point, so other points, or the same in another order, give garbage)."""
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(priors, dtype=np.float32).tobytes()).hexdigest()[:16]


def check_priors(state: dict, priors: np.ndarray, what: str) -> None:
    """One clear line when ``priors`` are not the ones the checkpoint was trained with."""
    want = state.get("priors_sha")
    if want is not None and want != priors_sha(priors):
        raise UserError(f"{what} was trained with other priors (sha {want}, these {priors_sha(priors)}): use the "
                        f"priors of its run (priors.npy in the run folder, or priors.source) or retrain")


def save_checkpoint(path: Path, net: torch.nn.Module, opt: torch.optim.Optimizer, sched: Any, epoch: int,
                    cfg: PipelineConfig, history: list[dict], priors: np.ndarray | None = None,
                    size_range: np.ndarray | None = None) -> None:
    """The training state; ``size_range`` (K, 2) the training instances' sizes (``pipelines.pose.size_prior``)."""
    state = {
        "version": CHECKPOINT_VERSION, "epoch": epoch, "config": to_dict(cfg), "model_config": to_dict(cfg.model),
        "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
        "torch_rng": torch.get_rng_state(), "history": history, "categories": cfg.categories.describe(),
    }
    if priors is not None:
        state["priors_sha"] = priors_sha(priors)
    if size_range is not None:
        state["size_range"] = np.asarray(size_range, dtype=np.float64).tolist()
    atomic_write(path, lambda p: torch.save(state, p))


def read_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"checkpoint not found: {path}")
    try:
        # weights_only: tensors, and dicts / lists / tuples of str, int, float, bool and None (what this project's
        # checkpoints hold); any other global (the way a pickle runs code) is refused before it runs
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"GLOBAL ([\w.]+) was not an allowed", str(e))
        raise UserError(f"checkpoint {path} needs {found.group(1) if found else 'a global'} to load, beyond the "
                        f"tensors and plain data of a checkpoint; it was not loaded and none of its code ran") from None
    except Exception as e:  # torch raises several types for a damaged file
        raise UserError(f"checkpoint does not load: {path} ({type(e).__name__})") from None
    if not isinstance(state, dict) or "model_config" not in state or "model" not in state:
        raise UserError(f"not a checkpoint of this project: {path}")
    return state


def history_minutes(history: list[dict]) -> float:
    """The training minutes of a checkpoint's history: the sum of its epochs' ``seconds``."""
    return sum(float(h.get("seconds", 0.0)) for h in history) / 60


def load_model(path: str | Path) -> tuple[torch.nn.Module, ModelConfig, dict]:
    """Rebuilds the network from a checkpoint alone; returns (net in eval mode, its config, the state)."""
    state = read_checkpoint(path)
    mcfg = from_dict(ModelConfig, state["model_config"], f"{path}: model_config")
    net = build_model(mcfg)
    _load_weights(net, state["model"], path)
    return net.eval(), mcfg, state


def _load_weights(net: torch.nn.Module, weights: dict, path: str | Path) -> None:
    mine = net.state_dict()
    missing = [k for k in mine if k not in weights]
    extra = [k for k in weights if k not in mine]
    shaped = [k for k in mine if k in weights and tuple(weights[k].shape) != tuple(mine[k].shape)]
    if missing or extra or shaped:
        what = (f"missing {missing[0]}" if missing else f"unexpected {extra[0]}" if extra else
                f"{shaped[0]} has shape {tuple(weights[shaped[0]].shape)}, expected {tuple(mine[shaped[0]].shape)}")
        raise UserError(f"checkpoint {path} is from another architecture ({what})")
    net.load_state_dict(weights)


# ---------------------------------------------------------------------------------------------
# The loop


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("train.device is 'cuda' but no CUDA device is available")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")


def _forward_losses(net, batch, weights, device, amp: torch.dtype | None = None):
    """The losses of one batch; with ``amp`` the network's forward runs under autocast to it, its outputs are
    cast back to fp32 before the losses."""
    from model.losses import total_loss
    from model.outputs import autocast_forward

    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items() if torch.is_tensor(v)}
    out = autocast_forward(net, tuple(batch[k] for k in ("rgb", "points", "choose", "cat_id", "prior")), amp)
    return total_loss(out, batch["prior"], batch["model"], batch["nocs"], weights)


def append_log(path: Path, row: dict, fields: tuple[str, ...] = LOG_FIELDS) -> None:
    """Appends one row to a CSV log (header first when new)."""
    new = not path.is_file()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        if new:
            w.writeheader()
        w.writerow({k: row.get(k, "") for k in fields})


def truncate_log(path: Path, start: int, fields: tuple[str, ...] = LOG_FIELDS) -> None:
    """Drops the rows of epochs >= start (an interrupted epoch after the checkpoint a run resumes from)."""
    if path.is_file():
        import io

        rows = [r for r in csv.DictReader(path.open()) if int(r["epoch"]) < start]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in fields})
        atomic_write_text(path, buf.getvalue())  # an interruption here keeps the old log whole


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a ``precision`` setting (auto / fp32 / bf16) on ``device``; None = fp32.

    auto picks bfloat16 where the hardware computes it natively: CUDA GPUs that support it, and CPUs
    with AMX or AVX512-BF16 (there it made Mask R-CNN and the paper-size 6D-ViT about 2x faster).
    """
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else None
    native = any(getattr(torch.cpu, f, lambda: False)() for f in
                 ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))
    return torch.bfloat16 if native else None


def train(cfg: PipelineConfig, run_dir: str | Path, priors: np.ndarray, resume: bool = False,
          validate=None, progress: bool = True) -> TrainResult:
    """Trains ``cfg.model``; returns the last checkpoint, the epochs done and whether the budget stopped it.

    ``validate(net, epoch, size_range) -> dict`` (optional) scores the quick validation subset (rank 0
    only); ``size_range`` is the training sizes this run stores in its checkpoint (``pipelines.pose.size_prior``).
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
        _load_weights(net, state["model"], last)
        opt.load_state_dict(state["optimizer"])  # moves the moments to the parameters' device
        sched.load_state_dict(state["scheduler"])
        if main:
            torch.set_rng_state(state["torch_rng"])
            truncate_log(log_path, start=state["epoch"] + 1)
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
        from pipelines.data.instance_cache import ensure_cache

        if main:
            cache = ensure_cache(sources, cfg.model.img_size, tc.cache_dir, tc.workers, progress)
        ddp.barrier(d)
        if not main:
            cache = ensure_cache(sources, cfg.model.img_size, tc.cache_dir, build_it=False)
    ds = TrainDataset(sources, priors, cfg.model.img_size, cfg.model.n_pts, augment=True, seed=tc.seed,
                      length=length, cache=cache, category_weights=tc.category_weights.as_tuple(cfg.categories.names),
                      hidden_mugs_symmetric=tc.hidden_mugs_symmetric)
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
                g["lr"] = lr_at(tc, epoch, gstep, progress_now)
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
        sched.step()  # kept for the checkpoint's format; lr_at sets every step's rate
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
            append_log(log_path, row)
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
