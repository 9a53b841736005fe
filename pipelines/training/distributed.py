"""Data-parallel training under torchrun: the process group, this process's rank, its share of a batch.

Launch (one process per GPU, or K processes on a CPU machine)::

    torchrun --nproc-per-node K -m pipelines.cli train --config FILE --out DIR
    torchrun --nnodes M --nproc-per-node K --rdzv-backend c10d --rdzv-endpoint HOST:29400 \\
        -m pipelines.cli train --config FILE --out DIR              # on each of M machines

torchrun sets RANK, LOCAL_RANK and WORLD_SIZE; without them (plain ``pipeline train``) this is
rank 0 of 1 and nothing is initialised. Backend: NCCL on CUDA (device cuda:LOCAL_RANK), gloo on CPU.

What a batch means. ``train.batch_size`` (and ``detector.batch_size``) is the global batch, over
all processes; each of K processes takes batch_size / K samples per step (batch_size must be a
multiple of K), ``iters_per_epoch`` counts global steps, and the learning rate is the config's,
unchanged. One epoch is one permutation of its sample indices, seeded by (seed, epoch) as in one
process; global step b takes perm[bB : (b+1)B] and rank r the r-th of its K equal slices. The
per-sample seeds are unchanged, so the union of the ranks' samples of an epoch is the one-process
epoch. With K > 1 a last partial global batch is dropped (unequal slices would weight samples
unequally). DDP averages the ranks' gradients: for losses that are means over samples (the pose
losses are), that is the gradient of the global batch, so the weights follow the one-process run
to float tolerance. Exceptions, by design: BatchNorm layers (the ``pt`` point backbone, a detector
with ``norm: batch``) normalise with each process's own batch, as DDP does without SyncBatchNorm;
dropout (PSP) draws other masks on each rank; and Mask R-CNN's losses are means over each image
batch's sampled anchors and RoIs, so its DDP gradient is the mean of the per-rank ones (as in
torchvision's reference scripts).

Files: rank 0 alone writes checkpoints, logs, progress and the report; every rank resumes from
the same checkpoint. Decisions that must agree (stop for the time budget, skip a step whose batch
failed to load on some rank, stop on a non-finite loss) are reduced over the ranks, so all of them
take the same branch. A rank that dies ends the job: torchrun stops the others and names the
failed rank; its own error line is in its log.
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.distributed as dist

from common.errors import UserError


@dataclass(frozen=True)
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1


SINGLE = Dist()


def _env_int(name: str) -> int | None:
    text = os.environ.get(name)
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        raise UserError(f"{name} must be an integer, got {text!r}") from None


def init_from_env(device: torch.device) -> Dist:
    """This process's place in a torchrun job (initialising the process group once), or SINGLE.

    device: where training runs (cuda picks NCCL and cuda:LOCAL_RANK, cpu gloo).
    """
    world = _env_int("WORLD_SIZE") or 1
    if world <= 1:
        return SINGLE
    rank, local = _env_int("RANK"), _env_int("LOCAL_RANK")
    if rank is None or local is None or "MASTER_ADDR" not in os.environ:
        raise UserError("WORLD_SIZE > 1 but RANK, LOCAL_RANK or MASTER_ADDR is not set: launch with torchrun")
    if not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(local)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo",
                                timeout=datetime.timedelta(minutes=30))
    return Dist(rank, world, local)


def device_for(d: Dist, device: torch.device) -> torch.device:
    """cuda:LOCAL_RANK for a CUDA job (one process per GPU), else ``device``."""
    return torch.device("cuda", d.local_rank) if device.type == "cuda" and d.active else device


def start(device: torch.device, batch_size: int, key: str) -> tuple[Dist, torch.device]:
    """A training loop's start: this process's place in the job, its device, the global batch checked."""
    d = init_from_env(device)
    per_rank_batch(batch_size, d, key)
    return d, device_for(d, device)


def wrap(net: torch.nn.Module, d: Dist, device: torch.device,
         find_unused_parameters: bool = False) -> torch.nn.Module:
    """``net`` in DistributedDataParallel under torchrun, else ``net`` itself."""
    if not d.active:
        return net
    return torch.nn.parallel.DistributedDataParallel(
        net, device_ids=[device.index] if device.type == "cuda" else None,
        find_unused_parameters=find_unused_parameters)


def per_rank_batch(batch_size: int, d: Dist, key: str) -> int:
    if batch_size % d.world:
        raise UserError(f"{key} ({batch_size}) is the global batch and must be a multiple of the number of "
                        f"processes ({d.world})")
    return batch_size // d.world


class GlobalBatchSampler(torch.utils.data.Sampler):
    """Index lists of this rank's share of each global batch of one epoch (see the module docstring).

    With one process: the batches of ``RandomSampler(generator=...)`` + ``batch_size``, last partial
    batch included.
    """

    def __init__(self, n: int, batch_size: int, generator: torch.Generator, d: Dist = SINGLE):
        if n < 1 or batch_size < 1:
            raise ValueError(f"need n >= 1 and batch_size >= 1, got {n}, {batch_size}")
        self.n, self.batch, self.d = n, batch_size, d
        self.per = per_rank_batch(batch_size, d, "the batch size")
        self.perm = torch.randperm(n, generator=generator).tolist()

    def __len__(self) -> int:
        full, rest = divmod(self.n, self.batch)
        return full + (1 if rest and not self.d.active else 0)

    def __iter__(self) -> Iterator[list[int]]:
        for b in range(len(self)):
            chunk = self.perm[b * self.batch:(b + 1) * self.batch]
            yield chunk[self.d.rank * self.per:(self.d.rank + 1) * self.per] if self.d.active else chunk


def _reduce(values: list[float], d: Dist, device: torch.device, op) -> list[float]:
    if not d.active:
        return list(values)
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t, op=op)
    return t.tolist()


def all_sum(values: list[float], d: Dist, device: torch.device) -> list[float]:
    """The sums over ranks of a few numbers (the values themselves with one process)."""
    return _reduce(values, d, device, dist.ReduceOp.SUM)


def max_over_ranks(values: list[float], d: Dist, device: torch.device) -> list[float]:
    """Elementwise maximum over ranks of a few numbers (the values themselves with one process)."""
    return _reduce(values, d, device, dist.ReduceOp.MAX)


def any_rank(flags: list[bool], d: Dist, device: torch.device) -> list[bool]:
    """Elementwise: is the flag set on any rank."""
    return [v > 0 for v in max_over_ranks([float(f) for f in flags], d, device)]


def barrier(d: Dist) -> None:
    if d.active:
        dist.barrier()


def shutdown(d: Dist) -> None:
    if d.active and dist.is_initialized():
        dist.destroy_process_group()
