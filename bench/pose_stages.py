"""Speed of the pose stages after the network, per frame: Umeyama + RANSAC, the scale check and the refinement.

    .venv/bin/python bench/pose_stages.py --run runs/default [--frames 100]

The run's network runs once per frame (ground-truth masks, the eval recipe); then, on the same network
outputs, each stage is timed over the frames: Umeyama + RANSAC (``recover_pose``), the depth scale check
(``check_scale`` within the checkpoint's training sizes), and the refinement twice: the frame's instances
in one batch, coarse to fine (``refine_poses``, what ``pipeline predict`` and the evaluation run), and the
per-instance search of every start on every point (``full_search_pose``, the refinement before the batch); with
the run's ``eval.refine_support`` (the default) the upright categories' starts turn about the support plane's
normal in both, its fit counted in the refinement's time. The batch's ICP about the normal alone
(``refine.HOLD_UP``, what the pipeline runs) and its starts of a bottle or can laid on its side (``sides``) have
no per-instance counterpart, so the two refinements' poses differ there: the agreement printed is of every
instance, the held ones included.
Prints seconds and frames/s of each, the pose stages' frames/s with either refinement, and how far the two
refinements' poses lie apart; appends a row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.record import append_row, load_note  # noqa: E402
from pipelines.checkpoints import load_model
from pipelines.config import load_pipeline_config  # noqa: E402
from pipelines.data.datasets import EvalDataset  # noqa: E402
from pipelines.data.size_prior import checkpoint_size_range
from pipelines.data.sources import resolve_source
from pipelines.pose.depth_stages import MIN_POOL_FRAMES, DepthJob, DepthMM, DepthStages, check_scales, resolve_workers  # noqa: E402
from pipelines.pose.frame_poses import NetworkEstimates, depth_job
from pipelines.pose.geometry import pose_errors
from pipelines.pose.refine import full_search_pose, refine_poses  # noqa: E402
from pipelines.pose.scale_check import FrameDepth  # noqa: E402
from pipelines.pose.support import support_axes, turned_onto
from pipelines.pose.umeyama_ransac import PoseEstimate, recover_pose, similarity_matrix  # noqa: E402


@torch.inference_mode()
def network_outputs(net, samples: list[dict], device: torch.device) -> tuple[np.ndarray, np.ndarray]:
    """NOCS estimates (B, N, 3) and reconstructed models (B, Nc, 3) of a frame's samples."""
    batch = {k: torch.from_numpy(np.stack([s[k] for s in samples])).to(device) for k in
             ("rgb", "points", "choose", "cat_id", "prior")}
    out = net(batch["rgb"], batch["points"], batch["choose"], batch["cat_id"], batch["prior"])
    recon = batch["prior"] + out.deform
    return (torch.softmax(out.assign, dim=-1) @ recon).cpu().numpy(), recon.cpu().numpy()


def frame_job(frame: tuple, source, sizes, spans, rng: np.random.Generator, raw_depth: bool = True,
              support: bool = True) -> DepthJob:
    """Umeyama + RANSAC of a frame's network outputs, here, and its depth stages' job (``depth_job``; its depth as
    read for a worker, or made into the scale check's ``FrameDepth`` here)."""
    item, nocs, model = frame
    samples = item["samples"]
    ests = [recover_pose(nocs[j], s["points"], s["raw_choose"], model[j], rng) for j, s in enumerate(samples)]
    depth = DepthMM(item["data"].depth, tuple(source.K))
    return depth_job(samples, NetworkEstimates(ests, nocs, model), depth if raw_depth else FrameDepth.from_mm(*depth),
                     sizes, True, True, spans, source.categories, support)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a run folder (its config.yaml, priors.npy and checkpoint)")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where the network runs")
    ap.add_argument("--workers", default="auto", help="worker processes of the pooled row (auto: one a core)")
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    run = Path(args.run)
    cfg = load_pipeline_config(run / "config.yaml")
    net, mcfg, state = load_model(run / "checkpoints" / "last.pt")
    device = torch.device(args.device)
    net = net.to(device).eval()
    sizes = checkpoint_size_range(state, "checkpoint")
    source = resolve_source(cfg.eval.source, cfg)
    spans = cfg.eval.refine_span_deg.as_tuple(cfg.categories.names)
    support = cfg.eval.refine_support
    ds = EvalDataset(source, np.load(run / "priors.npy"), mcfg.img_size, mcfg.n_pts, args.frames)
    frames = []
    t0 = time.perf_counter()
    for f in range(len(ds)):
        item = ds[f]
        if item is not None and item["samples"]:
            frames.append((item, *network_outputs(net, item["samples"], device)))
    t_net = time.perf_counter() - t0
    secs = dict.fromkeys(("umeyama", "scale", "batch", "loop"), 0.0)
    rng = np.random.default_rng(cfg.eval.seed)
    a_all, b_all, folds = [], [], []
    n_inst = 0
    for item, nocs, model in frames:
        samples = item["samples"]
        n_inst += len(samples)
        t = time.perf_counter()
        job = frame_job((item, nocs, model), source, sizes, spans, rng, raw_depth=False, support=support)
        depth, span = job.depth, job.spans
        t1 = time.perf_counter()
        checked = check_scales(job)
        t2 = time.perf_counter()
        sup = support_axes(depth, job.points, job.upright, job.lying)  # as the depth stages fit it
        ups = [None] * len(samples) if sup is None else sup.up
        batch = refine_poses(checked, list(job.points), model, depth, span, ups=ups,
                             sides=None if sup is None else sup.side)
        t3 = time.perf_counter()
        loop = []
        for e, s, m, sp, up in zip(checked, samples, model, span, ups):
            if up is not None and e.ok:  # the same starts: the pose turned onto the support's normal
                e = PoseEstimate(similarity_matrix(e.scale, turned_onto(e.sRT[:3, :3] / e.scale, up), e.sRT[:3, 3]),
                                 e.scale, e.size, True)
            loop.append(full_search_pose(e, s["points"], m, depth, span_deg=sp))
        t4 = time.perf_counter()
        for k, dt in zip(secs, (t1 - t, t2 - t1, t3 - t2, t4 - t3)):
            secs[k] += dt
        a_all += [e.sRT for e in batch]
        b_all += [e.sRT for e in loop]
        folds += [cfg.categories.folds()[int(s["cat_id"])] for s in samples]
    # the pose stages with the scale check and refinement in worker processes, frame after frame (what
    # `pipeline predict` and the evaluation run): Umeyama here, the pool started before the clock
    workers = resolve_workers(args.workers, MIN_POOL_FRAMES) if args.workers == "auto" else int(args.workers)
    pooled = []
    with DepthStages(workers) as stages:
        stages.submit(frame_job(frames[0], source, sizes, spans, np.random.default_rng(0), support=support),
                      lambda r: None)
        stages.drain()
        rng = np.random.default_rng(cfg.eval.seed)
        t = time.perf_counter()
        for fr in frames:
            stages.submit(frame_job(fr, source, sizes, spans, rng, support=support), lambda r: pooled.extend(r.final))
        stages.drain()
        t_pool = time.perf_counter() - t
    same = all(np.array_equal(a, e.sRT) for a, e in zip(a_all, pooled)) and len(pooled) == len(a_all)
    err = pose_errors(np.stack(a_all), np.stack(b_all), np.array(folds))
    n = len(frames)
    fps = {k: n / v for k, v in secs.items()}
    pose_batch = n / (secs["umeyama"] + secs["scale"] + secs["batch"])
    pose_loop = n / (secs["umeyama"] + secs["scale"] + secs["loop"])
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"{torch.get_num_threads()} threads"
    print(f"{run}: {n} frames, {n_inst} instances; network with its input crops {t_net:.1f} s ({n / t_net:.1f} "
          f"frames/s, {where})")
    print("| stage | s | frames/s |\n|---|---|---|")
    names = {"umeyama": "Umeyama + RANSAC", "scale": "scale check", "batch": "refinement, batch (coarse to fine)",
             "loop": "refinement, per instance (every start, every point)"}
    for k, name in names.items():
        print(f"| {name} | {secs[k]:.2f} | {fps[k]:.1f} |")
    print(f"| pose stages, batch refinement | {n / pose_batch:.2f} | {pose_batch:.1f} |")
    print(f"| pose stages, per-instance refinement | {n / pose_loop:.2f} | {pose_loop:.1f} |")
    print(f"| pose stages, batch refinement, {workers} worker processes | {t_pool:.2f} | {n / t_pool:.1f} |")
    print(f"the workers' poses {'are' if same else 'are NOT'} the same bytes as this process's")
    within = float(np.mean((err[:, 0] <= 1.0) & (err[:, 1] <= 0.5)))
    print(f"batch vs per-instance refinement: median {np.nanmedian(err[:, 0]):.2f} deg / {np.nanmedian(err[:, 1]):.2f}"
          f" cm apart; {100 * within:.0f} % of the poses within 1 deg and 5 mm")
    if not args.no_record:
        append_row("pose-stages", ["run", "frames / instances", "network (and input crops) frames/s",
                                   "Umeyama + RANSAC frames/s", "scale check frames/s",
                                   "refinement frames/s, batch / per instance",
                                   "pose stages frames/s, batch / per instance",
                                   "pose stages frames/s, worker processes", "threads", "load"],
                   [str(run), f"{n} / {n_inst}", f"{n / t_net:.1f} ({where})", f"{fps['umeyama']:.1f}",
                    f"{fps['scale']:.1f}",
                    f"{fps['batch']:.1f} / {fps['loop']:.1f}", f"{pose_batch:.1f} / {pose_loop:.1f}",
                    f"{n / t_pool:.1f} ({workers})",
                    torch.get_num_threads(), load_note()])


if __name__ == "__main__":
    main()
