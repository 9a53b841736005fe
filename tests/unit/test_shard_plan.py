"""--shard auto: the shard from a Slurm array's or a Kubernetes Indexed Job's environment, or one clear line."""

from __future__ import annotations

import pytest

from common.errors import UserError
from datagen.shard_plan import owned_frames, resolve_shard, shard_from_env, shard_of


def test_shard_of_is_the_owner_of_owned_frames():
    for n in (1, 2, 3, 8):
        for s in range(n):
            assert all(shard_of(i, n) == s for i in owned_frames(95, s, n))


@pytest.mark.parametrize("env, num_shards, want", [
    ({"SLURM_ARRAY_TASK_ID": "3", "SLURM_ARRAY_TASK_COUNT": "8", "SLURM_ARRAY_TASK_MIN": "0",
      "SLURM_ARRAY_TASK_MAX": "7"}, None, (3, 8)),
    ({"SLURM_ARRAY_TASK_ID": "0", "SLURM_ARRAY_TASK_COUNT": "1"}, None, (0, 1)),
    # a re-run of two failed shards (--array=3,5) with --num-shards: the task id is the shard
    ({"SLURM_ARRAY_TASK_ID": "5", "SLURM_ARRAY_TASK_COUNT": "2", "SLURM_ARRAY_TASK_MIN": "3",
      "SLURM_ARRAY_TASK_MAX": "5"}, 8, (5, 8)),
    ({"JOB_COMPLETION_INDEX": "2"}, 4, (2, 4)),
])
def test_shard_from_the_scheduler(env, num_shards, want):
    got = shard_from_env(num_shards, env)
    assert (got.index, got.count) == want


@pytest.mark.parametrize("env, num_shards, words", [
    ({}, None, "neither is set"),
    ({}, 4, "neither is set"),
    ({"SLURM_ARRAY_TASK_ID": "1"}, None, "SLURM_ARRAY_TASK_COUNT is not"),
    ({"SLURM_ARRAY_TASK_ID": "x", "SLURM_ARRAY_TASK_COUNT": "2"}, None, "must be an integer"),
    ({"SLURM_ARRAY_TASK_ID": "1", "SLURM_ARRAY_TASK_COUNT": "8", "SLURM_ARRAY_TASK_MIN": "1",
      "SLURM_ARRAY_TASK_MAX": "8"}, None, "not 0-7"),
    ({"SLURM_ARRAY_TASK_ID": "8", "SLURM_ARRAY_TASK_COUNT": "8"}, None, "not a shard of 8"),
    ({"SLURM_ARRAY_TASK_ID": "4", "SLURM_ARRAY_TASK_COUNT": "8"}, 4, "not a shard of 4"),
    ({"JOB_COMPLETION_INDEX": "0"}, None, "needs --num-shards"),
    ({"JOB_COMPLETION_INDEX": "4"}, 4, "not a shard of 4"),
    ({"JOB_COMPLETION_INDEX": "0", "SLURM_ARRAY_TASK_ID": "0"}, 2, "both"),
])
def test_missing_or_inconsistent_variables_are_one_line(env, num_shards, words):
    with pytest.raises(UserError, match=words) as e:
        shard_from_env(num_shards, env)
    assert "\n" not in str(e.value)


def test_explicit_shards():
    assert tuple(resolve_shard(0, None, {}))[:2] == (0, 1)
    assert tuple(resolve_shard(2, 3, {}))[:2] == (2, 3)
    with pytest.raises(UserError, match=r"\[0, --num-shards = 3\)"):
        resolve_shard(3, 3, {})
    assert resolve_shard("auto", 2, {"JOB_COMPLETION_INDEX": "1"}).source.startswith("Kubernetes")
