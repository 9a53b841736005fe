"""The depth stages frame after frame: worker processes give what this process gives, in order; errors reach
the frame they belong to; the worker count."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.pose.depth_stages import (
    MIN_POOL_FRAMES,
    DepthJob,
    DepthMM,
    DepthStages,
    resolve_workers,
    run_depth_stages,
)
from pipelines.pose.scale_check import FrameDepth
from tests.helpers import SCENE_K, mug_frame_instances


def _jobs(n: int) -> list[DepthJob]:
    """n frames of three instances each over a wall 0.9 m away, scale check and refinement on."""
    rng = np.random.default_rng(8)
    depth = np.full((48, 64), 900, np.uint16)
    jobs = []
    for f in range(n):
        ests, points, models, _ = mug_frame_instances(rng)
        nocs = [(p - e.sRT[:3, 3]) @ (e.sRT[:3, :3] / e.scale) / e.scale for e, p in zip(ests, points)]
        sizes = np.array([[0.05, 0.5]] * 6)
        jobs.append(DepthJob(ests, nocs, points, [np.arange(len(p)) for p in points], [0, 1, 2], models,
                             DepthMM(depth, SCENE_K), sizes if f % 2 else None, True, True, [180.0, 90.0, 30.0]))
    return jobs


def _poses(result) -> np.ndarray:
    return np.stack([e.sRT for e in result.checked + result.final])


def test_workers_give_the_bytes_of_this_process_in_order() -> None:
    jobs = _jobs(5)
    here = [_poses(run_depth_stages(j)) for j in jobs]
    # a FrameDepth made here is the DepthMM made into one
    j0 = jobs[0]._replace(depth=FrameDepth.from_mm(jobs[0].depth.depth, SCENE_K))
    np.testing.assert_array_equal(_poses(run_depth_stages(j0)), here[0])
    for workers in (0, 2):
        got = []
        with DepthStages(workers) as stages:
            for j in jobs:
                stages.submit(j, lambda r, got=got: got.append(_poses(r)))
        assert len(got) == len(jobs)
        for a, b in zip(got, here):
            np.testing.assert_array_equal(a, b)


def test_a_failing_job_reaches_its_own_handler_or_is_raised() -> None:
    jobs = _jobs(3)
    bad = jobs[1]._replace(cat_ids=[0, 1])  # one category short
    for workers in (0, 1):
        done, failed = [], []
        with DepthStages(workers) as stages:
            for k, j in enumerate([jobs[0], bad, jobs[2]]):
                stages.submit(j, lambda r, k=k, done=done: done.append(k),
                              on_error=lambda e, k=k, failed=failed: failed.append((k, str(e))))
        assert done == [0, 2]
        assert failed[0][0] == 1 and "expected 3 NOCS estimates" in failed[0][1]
        with pytest.raises(ValueError, match="expected 3 NOCS estimates"):
            with DepthStages(workers) as stages:
                stages.submit(bad, lambda r: None)
    with pytest.raises(ValueError, match="refine needs the frame's depth"):
        run_depth_stages(jobs[0]._replace(depth=None))


def test_the_worker_count() -> None:
    assert resolve_workers(3, 1) == 3 and resolve_workers(0, 1000) == 0
    assert resolve_workers("auto", MIN_POOL_FRAMES - 1) == 0
    assert resolve_workers("auto", MIN_POOL_FRAMES) in range(0, 9)
    for bad in (-1, "two", 1.5, True):
        with pytest.raises(ValueError, match="pose workers"):
            resolve_workers(bad, 100)
    with pytest.raises(ValueError, match="workers >= 0"):
        DepthStages(-1)


def test_intra_op_threads_are_set_inside_and_set_back(tmp_path) -> None:
    import torch

    from common.errors import UserError
    from pipelines.config import load_pipeline_config
    from pipelines.device import intra_op_threads
    from tests.helpers import write_config

    before = torch.get_num_threads()
    with intra_op_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with intra_op_threads(0):
        assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="threads must be >= 0"):
        with intra_op_threads(-1):
            pass
    with pytest.raises(UserError, match="eval.threads must be >= 0"):
        load_pipeline_config(write_config(tmp_path, eval={"threads": -1}))
    with pytest.raises(UserError, match="eval.pose_workers"):
        load_pipeline_config(write_config(tmp_path, eval={"pose_workers": "many"}))
