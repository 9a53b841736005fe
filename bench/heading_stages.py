"""Where a category's heading is lost: the rotation error of each pose stage, per category (ground-truth masks).

    .venv/bin/python bench/heading_stages.py --run runs/default                # its eval split
    .venv/bin/python bench/heading_stages.py --run runs/default --frames 40

For every ground-truth instance of the frames (the eval recipe's crops), the protocol's rotation error
(``pipelines.pose.geometry.pose_errors``: the y axes' angle for the symmetric cases, the full angle otherwise)
after each stage:
- oracle: Umeyama + RANSAC on the ground-truth NOCS of the same pixels (the labels and the fit; ~0 when both
  are right);
- NOCS alone: the rotation that best maps the network's NOCS estimate onto the ground-truth NOCS of the same
  points (Kabsch, centred): how far the network's NOCS map is turned, before any depth;
- Umeyama: Umeyama + RANSAC of the network's NOCS to the observed points (the paper's pipeline);
- scale check: after the depth scale check (within the checkpoint's training sizes);
- refined: after the depth refinement (``eval.refine``, with ``eval.refine_support`` as the run's config or
  ``--set`` says).
With ``--probes``, four more columns ask the refinement where it fails: from Umeyama's pose (after the scale
check) with the ground-truth model in place of the reconstruction ("refined, GT model"); from the true pose
turned about its up axis by 90 and by 180 degrees, with the ground-truth model; and from the true pose with
the reconstruction; and from Umeyama's pose about the support's normal as the run refines, with the
ground-truth model and with the category's prior (the mean shape) in place of the reconstruction. Prints per
category and stage the median rotation error and the share within 5 and 10
degrees (and 5 cm where the stage has a translation), and for the upright categories how many instances stand
on a support plane the depth shows (``pipelines.pose.support``) with the median angle between its normal and
their true up axis; one markdown table.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pipelines.checkpoints import load_model
from pipelines.config import load_pipeline_config
from pipelines.data.datasets import EvalDataset
from pipelines.data.frames import open_source
from pipelines.data.size_prior import checkpoint_size_range
from pipelines.evaluation.protocol import symmetry_folds
from pipelines.pose.depth_stages import DepthMM, run_depth_stages
from pipelines.pose.frame_poses import depth_job, network_estimates
from pipelines.pose.geometry import pose_errors
from pipelines.pose.refine import kabsch_batched, refine_poses, y_rotations
from pipelines.pose.scale_check import FrameDepth
from pipelines.pose.support import up_axes
from pipelines.pose.umeyama_ransac import PoseEstimate, recover_pose, similarity_matrix

STAGES = ("oracle", "NOCS alone", "Umeyama", "scale check", "refined")
PROBES = ("refined, GT model", "truth + 90°, GT model", "truth + 180°, GT model", "truth, reconstruction",
          "refined about the support, GT model", "refined about the support, prior")


def _probes(samples: list[dict], found, checked: list[PoseEstimate], truth: np.ndarray, frame: FrameDepth,
            spans: tuple[float, ...], cats, ups: list | None) -> dict[str, np.ndarray]:
    """The refinement from other starts or with the ground-truth model (``--probes``): {column: sRTs (I, 4, 4)}."""
    points = [s["points"].astype(np.float64) for s in samples]
    priors = np.stack([s["prior"] for s in samples]).astype(np.float64)
    gt_models = np.stack([s["model"] for s in samples]).astype(np.float64)
    span = [float(spans[int(s["cat_id"])]) for s in samples]

    def turned(deg: float) -> list[PoseEstimate]:
        turn = y_rotations(360 // int(deg))[1] if deg else np.eye(3)
        return [PoseEstimate(similarity_matrix(float(s["scale"]), s["rotation"] @ turn, s["translation"]),
                             float(s["scale"]), e.size, True) for s, e in zip(samples, checked)]

    def run(starts: list[PoseEstimate], models: np.ndarray, about=None) -> np.ndarray:
        return np.stack([e.sRT for e in refine_poses(starts, points, models, frame, span, ups=about)])

    return {"refined, GT model": run(checked, gt_models), "truth + 90°, GT model": run(turned(90), gt_models),
            "truth + 180°, GT model": run(turned(180), gt_models),
            "truth, reconstruction": run(turned(0), found.models.astype(np.float64)),
            "refined about the support, GT model": run(checked, gt_models, ups),
            "refined about the support, prior": run(checked, priors, ups)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="run folder (config.yaml, priors.npy, checkpoints/last.pt)")
    ap.add_argument("--split", default=None, help="frames of this split (default: the config's eval split)")
    ap.add_argument("--frames", type=int, default=0, help="at most this many frames, spread over the split (0: all)")
    ap.add_argument("--probes", action="store_true", help="also the refinement's probes (module doc)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the run's config, e.g. --set eval.refine_support=true")
    args = ap.parse_args()
    columns = STAGES + (PROBES if args.probes else ())
    run = Path(args.run)
    cfg = load_pipeline_config(run / "config.yaml", args.set)
    net, mcfg, state = load_model(run / "checkpoints" / "last.pt")
    priors = np.load(run / "priors.npy")
    source = open_source(cfg.dataset_root, args.split or cfg.eval.split)
    cats = source.categories
    sizes = checkpoint_size_range(state, "checkpoint", len(cats)) if cfg.eval.size_range else None
    spans = cfg.eval.refine_span_deg.as_tuple(cats.names)
    ds = EvalDataset(source, priors, mcfg.img_size, mcfg.n_pts, args.frames or None)
    rng = np.random.default_rng(cfg.eval.seed)
    errors: dict[str, dict[str, list[tuple[float, float]]]] = defaultdict(lambda: defaultdict(list))
    support: dict[str, list[float]] = defaultdict(list)  # per instance: its support's angle to its up axis, or nan
    for k in range(len(ds)):
        item = ds[k]
        if item is None or not item["samples"]:
            continue
        samples, lab = item["samples"], item["label"]
        kept = item["kept"]
        folds = symmetry_folds(np.asarray(lab["class_ids"])[kept],
                               np.asarray(lab.get("handle_visibility", np.ones(len(lab["class_ids"]))))[kept], cats)
        truth = np.stack([similarity_matrix(float(s["scale"]), s["rotation"], s["translation"]) for s in samples])
        found = network_estimates(net, samples, cfg.eval.batch_size, rng)
        depth = DepthMM(item["data"].depth, tuple(source.K))
        checked = run_depth_stages(depth_job(samples, found, depth, sizes, True, False, spans, cats)).final
        refined = run_depth_stages(depth_job(samples, found, depth, sizes, cfg.eval.scale_check, True, spans,
                                             cats, cfg.eval.refine_support)).final
        oracle = [recover_pose(s["nocs"], s["points"], s["raw_choose"], found.models[j], np.random.default_rng(0))
                  for j, s in enumerate(samples)]
        # NOCS alone: the network's NOCS turned onto the truth's, same points; its rotation error as a pose's
        R, _ = kabsch_batched(found.nocs.astype(np.float64), np.stack([s["nocs"] for s in samples]).astype(np.float64))
        alone = np.stack([similarity_matrix(1.0, t[:3, :3] / np.cbrt(np.linalg.det(t[:3, :3])) @ r, t[:3, 3])
                          for t, r in zip(truth, R)])
        poses = {"oracle": np.stack([e.sRT for e in oracle]), "NOCS alone": alone,
                 "Umeyama": np.stack([e.sRT for e in found.estimates]),
                 "scale check": np.stack([e.sRT for e in checked]), "refined": np.stack([e.sRT for e in refined])}
        names = [cats.names[int(smp["cat_id"])] for smp in samples]
        frame = FrameDepth.from_mm(item["data"].depth, tuple(source.K))
        found_ups = up_axes(frame, [smp["points"] for smp in samples], [not cats[name].can_lie for name in names])
        if args.probes:
            poses.update(_probes(samples, found, checked, truth, frame, spans, cats,
                                 found_ups if cfg.eval.refine_support else None))
        ups = found_ups or [None] * len(samples)
        for smp, name, up in zip(samples, names, ups):
            support[name].append(np.nan if up is None else
                                 float(np.degrees(np.arccos(np.clip(up @ smp["rotation"][:, 1], -1.0, 1.0)))))
        for stage, sRT in poses.items():
            err = pose_errors(sRT, truth, folds)  # (I, 2): degrees, cm
            for s, e in zip(samples, err):
                errors[cats.names[int(s["cat_id"])]][stage].append((float(e[0]), float(e[1])))
    print(f"{run}, {source.name} {args.split or cfg.eval.split}, {len(ds)} frames, ground-truth masks; per stage: "
          f"median rotation error (degrees), % within 5° / 10° (with 5 cm where the stage has a translation)\n")
    print("| category | instances | " + " | ".join(columns) + " | on a support: instances, up-axis angle |")
    print("|---|---|" + "---|" * len(columns) + "---|")
    for c in cats.names:
        if c not in errors:
            continue
        cells = []
        for stage in columns:
            e = np.asarray(errors[c][stage])
            ok_t = np.ones(len(e), bool) if stage == "NOCS alone" else e[:, 1] < 5
            cells.append(f"{np.median(e[:, 0]):.1f}° ({100 * np.mean((e[:, 0] < 5) & ok_t):.0f} / "
                         f"{100 * np.mean((e[:, 0] < 10) & ok_t):.0f})")
        a = np.asarray(support[c])
        on = a[np.isfinite(a)]
        cells.append(f"{len(on)}, {np.median(on):.2f}°" if len(on) else ("-" if cats[c].can_lie else "0"))
        print(f"| {c} | {len(errors[c]['oracle'])} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
