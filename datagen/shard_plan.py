"""Which frames a shard owns, and which shard this process is when a scheduler launched it.

Ownership. Frames are grouped in scene folders of ``FRAMES_PER_FOLDER`` (10, ``i // 10``); folder k
belongs to shard ``k % N``. A frame is a pure function of (config, seed, split, index), so the union
of the shards is byte-identical whatever N is, and any number of shards can write one folder at once.

Schedulers (``datagen render --shard auto``), read from the environment, never guessed:

- Slurm job arrays: the shard is ``SLURM_ARRAY_TASK_ID``; N is ``--num-shards`` when given, else
  ``SLURM_ARRAY_TASK_COUNT``, and then the array must be 0..N-1 (``--array=0-7``). With
  ``--num-shards`` any subset of 0..N-1 may run (``--array=3,5`` re-renders two shards).
- Kubernetes Indexed Jobs: the shard is ``JOB_COMPLETION_INDEX`` (0..completions-1); N must be
  given (``--num-shards``, the Job's ``completions``): the pod's environment does not hold it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import NamedTuple

from common.errors import UserError
from datagen.nocs_io import FRAMES_PER_FOLDER

SLURM_ID, SLURM_COUNT = "SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT"
SLURM_MIN, SLURM_MAX = "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_MAX"
K8S_INDEX = "JOB_COMPLETION_INDEX"


def owned_frames(n_frames: int, shard: int, num_shards: int) -> list[int]:
    """The frame indices of shard ``shard`` of ``num_shards``: whole scene folders, round robin."""
    if num_shards < 1 or not 0 <= shard < num_shards or n_frames < 0:
        raise ValueError(f"need n_frames >= 0 and 0 <= shard < num_shards, "
                         f"got {n_frames}, {shard}, {num_shards}")
    return [i for i in range(n_frames) if (i // FRAMES_PER_FOLDER) % num_shards == shard]


def shard_of(index: int, num_shards: int) -> int:
    """The shard that owns frame ``index`` when ``num_shards`` shards render a split."""
    if index < 0 or num_shards < 1:
        raise ValueError(f"need index >= 0 and num_shards >= 1, got {index}, {num_shards}")
    return (index // FRAMES_PER_FOLDER) % num_shards


class Shard(NamedTuple):
    index: int
    count: int
    source: str  # where it came from: "command line", "Slurm array task 3", ...


def _int_var(env: Mapping[str, str], name: str) -> int:
    text = env[name]
    try:
        return int(text)
    except ValueError:
        raise UserError(f"{name} must be an integer, got {text!r}") from None


def shard_from_env(num_shards: int | None, env: Mapping[str, str] | None = None) -> Shard:
    """The shard of this process from a Slurm array's or a Kubernetes Indexed Job's variables.

    num_shards: ``--num-shards`` if the user gave it (None otherwise). UserError, in one line, when
    the variables are missing, not integers, or disagree with each other or with ``num_shards``.
    """
    env = os.environ if env is None else env
    slurm, k8s = SLURM_ID in env, K8S_INDEX in env
    if slurm and k8s:
        raise UserError(f"--shard auto: both {SLURM_ID} and {K8S_INDEX} are set; give --shard I explicitly")
    if k8s:
        index = _int_var(env, K8S_INDEX)
        if num_shards is None:
            raise UserError(f"--shard auto under a Kubernetes Indexed Job needs --num-shards (the Job's completions); "
                            f"{K8S_INDEX} = {index}")
        source = f"Kubernetes job completion index {index}"
    elif slurm:
        index = _int_var(env, SLURM_ID)
        count = _int_var(env, SLURM_COUNT) if SLURM_COUNT in env else None
        if num_shards is None:
            if count is None:
                raise UserError(f"--shard auto: {SLURM_ID} is set but {SLURM_COUNT} is not; give --num-shards")
            lo = _int_var(env, SLURM_MIN) if SLURM_MIN in env else 0
            hi = _int_var(env, SLURM_MAX) if SLURM_MAX in env else count - 1
            if (lo, hi) != (0, count - 1):
                raise UserError(f"--shard auto: the Slurm array runs tasks {lo}-{hi} ({count} tasks), not "
                                f"0-{count - 1}: index the array from 0 (--array=0-{count - 1}) or give --num-shards")
            num_shards = count
        source = f"Slurm array task {index}"
    else:
        raise UserError(f"--shard auto needs {SLURM_ID} (a Slurm job array) or {K8S_INDEX} (a Kubernetes Indexed "
                        f"Job) in the environment; neither is set")
    if num_shards < 1 or not 0 <= index < num_shards:
        raise UserError(f"--shard auto: {source} is not a shard of {num_shards} (expected 0..{num_shards - 1})")
    return Shard(index, num_shards, source)


def resolve_shard(shard: str | int, num_shards: int | None, env: Mapping[str, str] | None = None) -> Shard:
    """``--shard`` (an index or ``auto``) and ``--num-shards`` (None = not given) as a checked Shard."""
    if shard == "auto":
        return shard_from_env(num_shards, env)
    try:
        index = int(shard)
    except (TypeError, ValueError):
        raise UserError(f"--shard must be a shard index or 'auto', got {shard!r}") from None
    count = 1 if num_shards is None else num_shards
    if count < 1 or not 0 <= index < count:
        raise UserError(f"--shard must be in [0, --num-shards = {count}), got {index}")
    return Shard(index, count, "command line")
