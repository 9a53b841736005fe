"""One frame's instances -> poses: the pose network, Umeyama + RANSAC, then the depth stages.

The one per-frame path of evaluation (``pipelines.evaluation.predictions``) and of ``pipeline predict``
(``pipelines.predict.user_frames``). A sample is one instance's network input: rgb, points, choose,
raw_choose (``pipelines.data.samples.crop_inputs``) with its cat_id (0-based) and prior. The network runs
in batches over a frame's samples, its NOCS estimate is ``softmax(A) (prior + D)`` and its model
``prior + D``; Umeyama + RANSAC fits cam_T_obj = [sR | t] from the NOCS estimate to the observed points,
drawing from the run's generator in sample order (so it stays in this process); the size is 2 max |p| per
axis of the model. Then, with the frame's depth, the scale check (``eval.scale_check``,
``pipelines.pose.scale_check``, within the category sizes of ``size_range`` where given) and the
refinement (``eval.refine``, ``pipelines.pose.refine``, its heading search reaching ``spans`` degrees a
category) run here or in worker processes (``pipelines.pose.depth_stages``), in order and with the same
results either way.

``FramePoser`` holds what every frame shares (``PoseContext``: the network and the stages' settings; the
generator, the depth stages and the clock) and hands each frame's ``PoseOutput`` list to the caller's
``then``, in frame order. ``estimate_poses`` runs every stage of one frame in this process.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from datagen.categories import NOCS, CategorySet
from pipelines.pose.depth_stages import DepthJob, DepthMM, DepthResult, DepthStages, run_depth_stages
from pipelines.pose.refine import rotation_change
from pipelines.pose.scale_check import FrameDepth
from pipelines.pose.umeyama_ransac import PoseEstimate, recover_pose


class PoseOutput(NamedTuple):
    """One instance's pose, its reconstructed model (Nc, 3), whether the depth check changed its scale,
    by how many degrees the depth refinement turned it (0 without refinement), and its pose before the
    refinement (the network's, through Umeyama and the scale check; the pose itself without refinement)."""

    estimate: PoseEstimate
    model: np.ndarray
    scale_corrected: bool
    turned_deg: float = 0.0
    unrefined: PoseEstimate | None = None


@dataclass
class StageTimes:
    """Seconds this process spent in the pose network, and in the pose stages after it: Umeyama + RANSAC, the
    scale check and the refinement where they run here, or the wait for them where workers run them (less the
    time of the callers' ``then``, which runs inside that wait)."""

    network: float = 0.0
    pose_stages: float = 0.0


class NetworkEstimates(NamedTuple):
    """The network's outputs for a frame's I samples and Umeyama's poses from them: estimates (I,), NOCS
    estimates (I, N, 3), reconstructed models (I, Nc, 3)."""

    estimates: list[PoseEstimate]
    nocs: np.ndarray
    models: np.ndarray


@torch.inference_mode()
def network_estimates(net: torch.nn.Module, samples: list[dict], batch_size: int, rng: np.random.Generator,
                      times: StageTimes | None = None) -> NetworkEstimates:
    """The network in batches over the samples, then Umeyama + RANSAC of each (drawing from ``rng`` in sample
    order)."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    device = next(net.parameters()).device
    ests, nocs_all, models = [], [], []
    for b0 in range(0, len(samples), batch_size):
        chunk = samples[b0 : b0 + batch_size]
        t = time.perf_counter()
        batch = {k: torch.from_numpy(np.stack([s[k] for s in chunk])).to(device) for k in
                 ("rgb", "points", "choose", "cat_id", "prior")}
        out = net(batch["rgb"], batch["points"], batch["choose"], batch["cat_id"], batch["prior"])
        recon = batch["prior"] + out.deform  # (B, Nc, 3)
        model = recon.float().cpu().numpy()
        nocs = (torch.softmax(out.assign, dim=-1) @ recon).float().cpu().numpy()  # (B, N, 3)
        t1 = time.perf_counter()
        ests += [recover_pose(nocs[j], smp["points"], smp["raw_choose"], model[j], rng)  # draws: in order
                 for j, smp in enumerate(chunk)]
        nocs_all += list(nocs)
        models += list(model)
        if times is not None:
            times.network += t1 - t
            times.pose_stages += time.perf_counter() - t1
    if not samples:
        return NetworkEstimates([], np.zeros((0, 0, 3), np.float32), np.zeros((0, 0, 3), np.float32))
    return NetworkEstimates(ests, np.stack(nocs_all), np.stack(models))


def _check_stages(depth: FrameDepth | DepthMM | None, refine: bool, spans: Sequence[float] | None,
                  categories: CategorySet) -> None:
    if refine and depth is None:
        raise ValueError("pose stages: refine needs the frame's depth")
    if spans is not None and len(spans) != len(categories):
        raise ValueError(f"pose stages: expected spans of the {len(categories)} categories, got {len(spans)}")


def depth_job(samples: list[dict], found: NetworkEstimates, depth: FrameDepth | DepthMM | None,
              size_range: np.ndarray | None = None, scale_check: bool = True, refine: bool = False,
              spans: Sequence[float] | None = None, categories: CategorySet = NOCS,
              support: bool = False) -> DepthJob:
    """The depth stages' job of a frame's samples (the module doc says which stages run); ``spans``: one per
    category of ``categories``, in its order (None: all headings); ``support``: the refinement also starts from
    the frame's support plane for the categories that stand upright (``pipelines.pose.support``)."""
    _check_stages(depth, refine, spans, categories)
    cats = [int(smp["cat_id"]) for smp in samples]
    upright = [True] * len(cats) if support else None
    lying = [categories[categories.names[c]].can_lie for c in cats] if support else None
    return DepthJob(found.estimates, found.nocs, [smp["points"] for smp in samples],
                    [smp["raw_choose"] for smp in samples], cats, found.models, depth, size_range, scale_check,
                    refine, None if spans is None else [float(spans[c]) for c in cats], upright, lying)


def pose_outputs(found: NetworkEstimates, done: DepthResult, cat_ids: Sequence[int],
                 categories: CategorySet = NOCS) -> list[PoseOutput]:
    """Each sample's ``PoseOutput``: its final pose, model, whether the scale check changed the scale, and how far
    the refinement turned it."""
    folds = categories.folds()
    return [PoseOutput(final, m, checked.scale != est.scale, rotation_change(checked, final, folds=folds[int(c)]),
                       checked)
            for c, est, checked, final, m in zip(cat_ids, found.estimates, done.checked, done.final, found.models)]


def estimate_poses(net: torch.nn.Module, samples: list[dict], batch_size: int, rng: np.random.Generator,
                   times: StageTimes | None = None, depth: FrameDepth | None = None,
                   size_range: np.ndarray | None = None, scale_check: bool = True,
                   refine: bool = False, spans: Sequence[float] | None = None,
                   categories: CategorySet = NOCS) -> list[PoseOutput]:
    """The pose of each sample of one frame, every stage in this process.

    With ``depth`` (the frame's depth and intrinsics): if ``scale_check``, each Umeyama scale is checked
    against the depth, among the sizes ``size_range`` (K, 2) admits for the sample's category where it is
    given; then if ``refine``, each pose is refined against the sample's points and the depth, its heading
    search reaching ``spans[category]`` degrees (one per category of ``categories``, in its order; None: all
    headings).
    """
    _check_stages(depth, refine, spans, categories)  # before the network runs
    found = network_estimates(net, samples, batch_size, rng, times)
    t = time.perf_counter()
    job = depth_job(samples, found, depth, size_range, scale_check, refine, spans, categories)
    done = run_depth_stages(job)
    if times is not None:
        times.pose_stages += time.perf_counter() - t
    return pose_outputs(found, done, job.cat_ids, categories)


@dataclass(frozen=True)
class PoseContext:
    """What every frame of a prediction shares: the network, its batch, the categories and the depth stages'
    settings (``spans``: the heading search's degrees, one per category in class-id order)."""

    net: torch.nn.Module
    categories: CategorySet
    batch_size: int = 16
    scale_check: bool = False
    size_range: np.ndarray | None = None
    refine: bool = False
    spans: tuple[float, ...] | None = None
    support: bool = True  # the refinement searches about the support plane's normal (``eval.refine_support``)

    @property
    def uses_depth(self) -> bool:
        return self.scale_check or self.refine


class FramePoser:
    """The per-frame path over a run of frames: ``submit`` each frame's samples, ``close`` at the end (or leave
    the ``with`` block); every frame's ``then`` is called in submission order. ``workers``: processes of the
    depth stages (0: here); ``times``: the network's and the pose stages' seconds so far."""

    def __init__(self, context: PoseContext, rng: np.random.Generator, workers: int = 0) -> None:
        _check_stages(None, False, context.spans, context.categories)
        self.context = context
        self.rng = rng
        self.times = StageTimes()
        self._then_seconds = 0.0  # of the callers' ``then``, which runs inside the pose stages' clock
        self._stages: DepthStages | None = DepthStages(workers)

    def submit(self, samples: list[dict], depth_mm: np.ndarray, K: Sequence[float],
               then: Callable[[list[PoseOutput]], None],
               on_error: Callable[[Exception], None] | None = None) -> None:
        """One frame: its samples through the network and Umeyama here, then its depth stages (``depth_mm`` (H, W)
        millimetres, intrinsics ``K`` = (fx, fy, cx, cy)), whose outputs go to ``then``; a failure of those to
        ``on_error`` where given (else it is raised, here or from a later call)."""
        ctx = self.context
        depth = DepthMM(depth_mm, tuple(K)) if ctx.uses_depth else None
        found = network_estimates(ctx.net, samples, ctx.batch_size, self.rng, self.times)
        job = depth_job(samples, found, depth, ctx.size_range, ctx.scale_check, ctx.refine, ctx.spans,
                        ctx.categories, ctx.support)

        def deliver(done: DepthResult) -> None:
            t = time.perf_counter()
            try:
                try:
                    outputs = pose_outputs(found, done, job.cat_ids, ctx.categories)
                except Exception as e:  # noqa: BLE001 - the frame's, as a failure of its depth stages would be
                    if on_error is None:
                        raise
                    on_error(e)
                    return
                then(outputs)
            finally:
                self._then_seconds += time.perf_counter() - t

        with self._clock():  # the frame's stages here, or a wait for a worker's
            self._stages.submit(job, deliver, on_error)

    def close(self) -> None:
        """Hands on the last frames' outputs and stops the workers."""
        if self._stages is not None:
            try:
                with self._clock():
                    self._stages.close()
            finally:
                self._stages = None

    @contextlib.contextmanager
    def _clock(self):
        """Adds the block's seconds to the pose stages', less those the callers' ``then`` took inside it."""
        t, then0 = time.perf_counter(), self._then_seconds
        try:
            yield
        finally:
            self.times.pose_stages += time.perf_counter() - t - (self._then_seconds - then0)

    def __enter__(self) -> FramePoser:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif self._stages is not None:
            self._stages.__exit__(exc_type, exc, tb)  # an error: what is pending is dropped
            self._stages = None
