"""The pose stages that read a frame's depth, the scale check and the refinement, frame after frame, in this
process or in a pool of worker processes.

A frame's poses go: Umeyama + RANSAC (``umeyama_ransac``, in the caller: it draws from the run's generator,
frame after frame), then the depth scale check (``scale_check``), then the refinement (``refine``). The last two
are NumPy and KD-tree queries of a few hundred points at a time, on one core, and take most of the time after
the network (their times: BENCHMARKS.md, "Speed"). A
query is too short to share among threads under the GIL, but frames are independent: a pool of processes takes
them in turn. The results come back in the order the frames went in, and they are the same bytes as in one
process, since no draw is made after Umeyama.

``DepthStages(workers)`` runs them: ``submit(job, then, on_error)`` hands ``then`` the frame's ``DepthResult`` (or
``on_error`` the job's error), at once with 0 workers, else once the frame is done and every frame before it
has been handed on; ``close`` (or leaving the ``with`` block) waits for the rest. At most PENDING_PER_WORKER
frames a worker are in flight, so that a long evaluation holds a few frames in memory, not all. Each worker
runs its BLAS and OpenMP on one thread (a second would only contend with the other workers), and so does
this process's BLAS while the stages run. ``resolve_workers`` turns ``eval.pose_workers`` into a count.

Conventions: as in ``scale_check`` and ``refine`` (OpenCV camera frame, metres; models in NOCS units).
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from typing import NamedTuple

import numpy as np

from pipelines.data.size_prior import admissible
from pipelines.pose.refine import refine_poses
from pipelines.pose.scale_check import FrameDepth, check_scale
from pipelines.pose.support import support_axes
from pipelines.pose.umeyama_ransac import PoseEstimate

MAX_AUTO_WORKERS = 8
MIN_POOL_FRAMES = 16  # ``auto`` starts no pool for fewer frames: its start (about a second) would not pay off
PENDING_PER_WORKER = 2


class DepthMM(NamedTuple):
    """A frame's depth as read, (H, W) uint16 millimetres, and its K = (fx, fy, cx, cy): what a job carries to a
    worker, which makes its ``FrameDepth`` (half the bytes of the float map, and the worker's time, not ours)."""

    depth: np.ndarray
    K: tuple[float, float, float, float]


class DepthJob(NamedTuple):
    """The depth stages' inputs of one frame's I instances: Umeyama's estimates (I,), the NOCS estimates
    (I, N, 3), the observed points (I, N, 3) and their pixel indices (I, N) (``raw_choose``: repeats count once),
    category indices (I,), reconstructed models (I, Nc, 3), the frame's depth, the
    categories' size range (K, 2) or None, which stages run, each instance's heading span in degrees (I,), and
    whether the refinement may turn it onto the frame's support plane (I,) (``pipelines.pose.support``; None: no)
    and whether its category may lie on its side (I,) (then it also starts laid on its side on the plane).
    The depth: a ``FrameDepth``, or the ``DepthMM`` it is made from (None: neither stage runs)."""

    estimates: list[PoseEstimate]
    nocs: Sequence[np.ndarray]
    points: Sequence[np.ndarray]
    raw_choose: Sequence[np.ndarray]
    cat_ids: Sequence[int]
    models: np.ndarray
    depth: FrameDepth | DepthMM | None
    size_range: np.ndarray | None = None
    scale_check: bool = True
    refine: bool = False
    spans: Sequence[float] | None = None
    upright: Sequence[bool] | None = None  # per instance: it may take the support's up axis (None: no support)
    lying: Sequence[bool] | None = None  # per instance: its category may lie on its side (``support.support_axes``)


class DepthResult(NamedTuple):
    """Each instance's pose after the scale check (``checked``) and after the refinement (``final``); a stage that
    did not run passes its input on."""

    checked: list[PoseEstimate]
    final: list[PoseEstimate]


def run_depth_stages(job: DepthJob) -> DepthResult:
    """The scale check (with ``job.scale_check`` and a depth) and the refinement (with ``job.refine``) of one
    frame's instances, here."""
    n = len(job.estimates)
    if not (len(job.nocs) == len(job.points) == len(job.raw_choose) == len(job.cat_ids) == len(job.models) == n):
        raise ValueError(f"depth stages: expected {n} NOCS estimates, point sets, pixel indices, categories and "
                         f"models, got {len(job.nocs)}, {len(job.points)}, {len(job.raw_choose)}, "
                         f"{len(job.cat_ids)} and {len(job.models)}")
    if job.refine and job.depth is None:
        raise ValueError("depth stages: refine needs the frame's depth")
    if isinstance(job.depth, DepthMM):
        job = job._replace(depth=FrameDepth.from_mm(job.depth.depth, job.depth.K))
    checked = check_scales(job) if job.depth is not None and job.scale_check else list(job.estimates)
    final = checked
    if job.refine and n:  # the frame's instances in one batch
        spans = [180.0] * n if job.spans is None else [float(x) for x in job.spans]
        sup = support_axes(job.depth, job.points, job.upright, job.lying)  # the frame's support, once
        final = refine_poses(checked, list(job.points), np.asarray(job.models), job.depth, spans,
                             ups=None if sup is None else sup.up, sides=None if sup is None else sup.side)
    return DepthResult(checked, final)


_LIMITS = []


def _one_thread_each() -> None:
    """A worker's start: one thread for each of its BLAS and OpenMP libraries (it is one core's share; their
    own threads on tiny matrices only contend with the other workers; BENCHMARKS.md, "Speed")."""
    from threadpoolctl import threadpool_limits

    _LIMITS.append(threadpool_limits(limits=1))


def check_scales(job: DepthJob) -> list[PoseEstimate]:
    """The scale check of each instance of a job whose depth is a ``FrameDepth``, within its category's sizes
    where the job has a size range."""
    return [check_scale(est, job.nocs[j], job.points[j], job.raw_choose[j], job.models[j], job.depth,
                        size_bounds=None if job.size_range is None else admissible(job.size_range, int(job.cat_ids[j])))
            for j, est in enumerate(job.estimates)]


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def resolve_workers(setting: int | str, frames: int) -> int:
    """The worker processes for ``frames`` frames: ``setting`` itself (0: in this process), or for ``auto`` one a
    core (at most MAX_AUTO_WORKERS), none for fewer than MIN_POOL_FRAMES frames or on a single core."""
    if setting == "auto":
        cores = min(available_cores(), MAX_AUTO_WORKERS)
        return cores if frames >= MIN_POOL_FRAMES and cores > 1 else 0
    if isinstance(setting, bool) or not isinstance(setting, int) or setting < 0:
        raise ValueError(f"pose workers must be 'auto' or an integer >= 0, got {setting!r}")
    return setting


class DepthStages:
    """Runs ``DepthJob``s in order, here (``workers`` 0) or in that many spawned processes (module docstring)."""

    def __init__(self, workers: int = 0) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
            raise ValueError(f"DepthStages: expected workers >= 0, got {workers!r}")
        self.workers = workers
        # spawned, not forked: the caller holds torch's threads (and may hold CUDA), which a fork does not survive
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_one_thread_each) if workers else None
        self._pending: deque[tuple[Future, Callable, Callable | None]] = deque()
        # here too one BLAS thread while the stages run: on matrices this small a second thread only spins, on a
        # core the workers (or this process's own next frame) would use (the network's OpenMP threads are kept)
        from threadpoolctl import threadpool_limits

        self._limits = threadpool_limits(limits=1, user_api="blas")

    def submit(self, job: DepthJob, then: Callable[[DepthResult], None],
               on_error: Callable[[Exception], None] | None = None) -> None:
        """Runs ``job`` and hands its result to ``then``, in submission order. Where the job fails, ``on_error``
        gets its error instead; without one, the error is raised here or from a later ``submit`` / ``close``."""
        if self._pool is None:
            fut: Future = Future()
            try:
                fut.set_result(run_depth_stages(job))
            except Exception as e:  # noqa: BLE001 - handed on as a worker's would be
                fut.set_exception(e)
            self._pending.append((fut, then, on_error))
        else:
            self._pending.append((self._pool.submit(run_depth_stages, job), then, on_error))
        while len(self._pending) > PENDING_PER_WORKER * self.workers:
            self._deliver()

    def _deliver(self) -> None:
        fut, then, on_error = self._pending.popleft()
        if on_error is not None and fut.exception() is not None:
            on_error(fut.exception())
        else:
            then(fut.result())

    def drain(self) -> None:
        """Hands on every pending result; the workers stay."""
        while self._pending:
            self._deliver()

    def close(self) -> None:
        """Hands on every pending result, then stops the workers."""
        try:
            self.drain()
        finally:
            self._shutdown()

    def _shutdown(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._pending.clear()
        if self._limits is not None:
            self._limits.restore_original_limits()
            self._limits = None

    def __enter__(self) -> DepthStages:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # an error: what is pending is dropped
            self._shutdown()
