"""The depth refinement's constants, tried on one checkpoint: NOCS metrics for each variant in one pass.

    .venv/bin/python bench/refine_variants.py --run runs/default --frames 30 \
        --variants none,default,trim0.9,free0.5,iters15,headings8

The network runs once per frame (ground-truth masks, the eval recipe, the scale check within the
checkpoint's training sizes); each variant then refines the same checked poses with
``pipelines.pose.refine.refine_pose`` and is scored by the NOCS protocol (published IoU). A variant is
``none`` (no refinement), ``default`` (the module's constants) or ``+``-joined changes of them:
``headingsN``, ``itersN``, ``freeX`` (FREE_WEIGHT), ``marginX`` (metres), ``capX``, ``trimX``
(each ICP step fits the nearest fraction X of the pairs; the default fits all) and ``spanC:X/C:X``
(category C's heading search reaches X degrees, as ``eval.refine_span_deg``; 180 for the rest),
``coarseP:I:K`` (every start first fitted to P points for I steps, the K best go on; K 0: every start on
every point) and ``loop`` (the per-instance search on every point, ``full_search_pose``, one instance at a
time: the refinement before the batch; ``trimX`` needs it).
Prints one line per variant: its refinement seconds, 3D50, 5°5cm, 10°5cm, and per category 3D50 / 10°5cm /
median rotation error.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pipelines.checkpoints import load_model
from pipelines.config import HeadingSpans, load_pipeline_config  # noqa: E402
from pipelines.data.datasets import EvalDataset  # noqa: E402
from pipelines.data.size_prior import checkpoint_size_range
from pipelines.data.sources import resolve_source
from pipelines.evaluation.protocol import evaluate, is_symmetric
from pipelines.evaluation.results import instance_ground_truth
from pipelines.pose.frame_poses import estimate_poses
from pipelines.pose.geometry import pose_errors
from pipelines.pose.refine import full_search_pose, refine_poses  # noqa: E402
from pipelines.pose.scale_check import FrameDepth  # noqa: E402

KEYS = {"headings": ("headings", int), "iters": ("iterations", int), "free": ("free_weight", float),
        "margin": ("margin", float), "cap": ("cap", float), "trim": ("trim", float),
        "coarse": ("coarse", lambda v: dict(zip(("coarse_points", "coarse_iterations", "keep"),
                                                map(int, v.split(":"))))),
        "span": ("spans", lambda v: HeadingSpans(**{c: float(x) for c, x in (kv.split(":") for kv in v.split("/"))}))}


def parse(variant: str) -> tuple[dict, tuple[float, ...]] | None:
    """The variant's keyword arguments of ``refine_pose`` and its six spans (category order); None for none."""
    if variant == "none":
        return None
    kw: dict = {"spans": HeadingSpans()}
    for part in variant.split("+"):
        if part in ("default", "loop"):
            kw["loop"] = kw.get("loop", False) or part == "loop"
            continue
        key = next((k for k in KEYS if part.startswith(k)), None)
        if key is None:
            raise SystemExit(f"unknown variant part {part!r} (expected default or one of {sorted(KEYS)} + a value)")
        name, cast = KEYS[key]
        kw[name] = cast(part[len(key):])
    kw.update(kw.pop("coarse", {}))
    return kw, kw.pop("spans").as_tuple()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="a run folder (its config.yaml, priors.npy and checkpoint)")
    ap.add_argument("--frames", type=int, default=30, help="eval frames (spread over the split)")
    ap.add_argument("--variants", default="none,default")
    args = ap.parse_args()
    run = Path(args.run)
    torch.set_num_threads(1)
    cfg = load_pipeline_config(run / "config.yaml")
    net, mcfg, state = load_model(run / "checkpoints" / "last.pt")
    priors = np.load(run / "priors.npy")
    sizes = checkpoint_size_range(state, "checkpoint")
    source = resolve_source(cfg.eval.source, cfg)
    ds = EvalDataset(source, priors, mcfg.img_size, mcfg.n_pts, args.frames)
    variants = {v: parse(v) for v in args.variants.split(",")}
    results = {v: [] for v in variants}
    rot = {v: [] for v in variants}
    secs = dict.fromkeys(variants, 0.0)
    rng = np.random.default_rng(cfg.eval.seed)
    for f in range(len(ds)):
        item = ds[f]
        if item is None:
            continue
        lab, samples, kept = item["label"], item["samples"], item["kept"]
        frame = FrameDepth.from_mm(item["data"].depth, source.K)
        outs = estimate_poses(net, samples, 32, rng, depth=frame, size_range=sizes)
        gts = [instance_ground_truth(lab, i, source.models) for i in range(len(lab["instance_ids"]))]
        hv = np.asarray(lab.get("handle_visibility", np.ones(len(gts))), np.int64).reshape(-1)
        for v, kw in variants.items():
            RTs, sizes_out = [], []
            refined = None
            if kw is not None:
                icp, spans = {k: x for k, x in kw[0].items() if k != "loop"}, kw[1]
                t0 = time.perf_counter()
                if kw[0].get("loop"):
                    refined = [full_search_pose(out.estimate, smp["points"], out.model, frame, **icp,
                                                span_deg=spans[int(smp["cat_id"])]) for smp, out in zip(samples, outs)]
                else:
                    refined = refine_poses([o.estimate for o in outs], [smp["points"] for smp in samples],
                                           np.stack([o.model for o in outs]), frame,
                                           [spans[int(smp["cat_id"])] for smp in samples], **icp)
                secs[v] += time.perf_counter() - t0
            for n_i, (i, out) in enumerate(zip(kept, outs)):
                est = out.estimate if refined is None else refined[n_i]
                RTs.append(est.sRT)
                sizes_out.append(est.size)
                sym = is_symmetric(np.array([lab["class_ids"][i]]), hv[i : i + 1])
                rot[v].append((int(lab["class_ids"][i]), pose_errors(est.sRT[None], gts[i][0][None], sym)[0, 0]))
            results[v].append({
                "image_path": item["prefix"], "gt_class_ids": np.asarray(lab["class_ids"], np.int64),
                "gt_bboxes": np.asarray(lab["bboxes"], np.int64).reshape(-1, 4),
                "gt_RTs": np.stack([g[0] for g in gts]), "gt_scales": np.stack([g[1] for g in gts]),
                "gt_handle_visibility": hv, "pred_class_ids": np.asarray([lab["class_ids"][i] for i in kept], np.int64),
                "pred_bboxes": np.asarray([lab["bboxes"][i] for i in kept], np.int64).reshape(-1, 4),
                "pred_scores": np.ones(len(kept)), "pred_RTs": np.stack(RTs), "pred_scales": np.stack(sizes_out)})
    for v in variants:
        m = evaluate(results[v], formulas=("published",))["published"]
        s = m.summary()
        r = np.array(rot[v])
        cats = " ".join(f"{c} {100 * m.summary(c)['3D50']:.0f}/{100 * m.summary(c)['10deg5cm']:.0f}/"
                        f"{np.median(r[r[:, 0] == k + 1, 1]):.0f}°" for k, c in enumerate(m.classes))
        print(f"{v}: {secs[v]:.1f} s, 3D50 {100 * s['3D50']:.1f}, 5°5cm {100 * s['5deg5cm']:.1f}, "
              f"10°5cm {100 * s['10deg5cm']:.1f} | {cats}", flush=True)


if __name__ == "__main__":
    main()
