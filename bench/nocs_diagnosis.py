"""What the assignment matrix does per category: entropy, NOCS spread, NOCS error and Umeyama's scale.

    .venv/bin/python bench/nocs_diagnosis.py --run runs/default                # its eval split
    .venv/bin/python bench/nocs_diagnosis.py --run runs/default --split train --frames 40

For every ground-truth instance of the frames (ground-truth masks, the eval recipe), with A =
softmax(assignment logits) (N, Nc) and the reconstruction M = prior + D (Nc, 3):
- entropy: the mean over points of -sum_j A_ij log A_ij (log Nc for a uniform row);
- max A: the mean over points of the row's largest weight;
- spread: the RMS distance of the NOCS estimate A M to its centroid over that of the ground-truth
  NOCS (1 = as spread as the truth; below 1, collapsed towards the middle);
- NOCS error: the mean L2 distance of the NOCS estimate to the ground truth (NOCS units);
- scale: Umeyama + RANSAC's scale over the true scale (medians);
- |D|: the mean over prior points of the deformation's length (NOCS units; 0 = the prior unchanged);
- spread x / y / z: the standard deviation of each NOCS coordinate of the estimate over the ground
  truth's (medians): which axes collapse (y is the up axis of every category);
- up-axis error: the angle between the estimated and the true y axis, from Umeyama + RANSAC and from a
  fit with one scale per NOCS axis (``target ~ R diag(a) source + t`` by alternating least squares on
  RANSAC's inliers; not in the pipeline), and the full rotation error of Umeyama + RANSAC (medians, degrees).
Prints one markdown row per category.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from datagen.categories import CATEGORIES  # noqa: E402
from pipelines.checkpoints import load_model
from pipelines.config import load_pipeline_config  # noqa: E402
from pipelines.data.datasets import EvalDataset  # noqa: E402
from pipelines.data.frames import open_source  # noqa: E402
from pipelines.pose.geometry import pose_errors
from pipelines.pose.umeyama_ransac import ransac_umeyama, recover_pose, similarity_matrix, unique_valid_rows  # noqa: E402


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(((x - x.mean(0)) ** 2).sum(1).mean()))


def _axis_scaled_rotation(source: np.ndarray, target: np.ndarray, rotation: np.ndarray, iterations: int = 20
                           ) -> np.ndarray:
    """R of ``target ~ R diag(a) source + t``: a_k = sum (R^T y)_k x_k / sum x_k^2, then R by Procrustes (centred)."""
    x, y = source - source.mean(0), target - target.mean(0)
    r = rotation
    for _ in range(iterations):
        a = np.maximum(((y @ r) * x).sum(0) / np.maximum((x * x).sum(0), 1e-18), 1e-9)
        u, _, vt = np.linalg.svd(y.T @ (x * a))
        r = (u * np.array([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])) @ vt
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="run folder (config.yaml, priors.npy, checkpoints/last.pt)")
    ap.add_argument("--split", default=None, help="frames of this split (default: the config's eval split)")
    ap.add_argument("--frames", type=int, default=0, help="at most this many frames, spread over the split (0: all)")
    args = ap.parse_args()
    run = Path(args.run)
    cfg = load_pipeline_config(run / "config.yaml")
    net, mcfg, _ = load_model(run / "checkpoints" / "last.pt")
    net.eval()
    priors = np.load(run / "priors.npy")
    source = open_source(cfg.dataset_root, args.split or cfg.eval.split)
    ds = EvalDataset(source, priors, mcfg.img_size, mcfg.n_pts, args.frames or None)
    rng = np.random.default_rng(0)
    stats: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    with torch.inference_mode():
        for k in range(len(ds)):
            item = ds[k]
            if item is None or not item["samples"]:
                continue
            samples = item["samples"]
            b = {key: torch.from_numpy(np.stack([s[key] for s in samples]))
                 for key in ("rgb", "points", "choose", "cat_id", "prior")}
            out = net(b["rgb"], b["points"], b["choose"], b["cat_id"], b["prior"])
            p = torch.softmax(out.assign.float(), -1)  # (B, N, Nc)
            entropy = (-(p * torch.log(p.clamp_min(1e-12))).sum(-1).mean(-1)).numpy()  # (B,)
            max_p = p.max(-1).values.mean(-1).numpy()  # (B,)
            deform = out.deform.float().norm(dim=-1).mean(-1).numpy()  # (B,)
            recon = (b["prior"] + out.deform).float()  # (B, Nc, 3)
            nocs = (p @ recon).numpy()  # (B, N, 3)
            recon = recon.numpy()
            for j, s in enumerate(samples):
                st = stats[CATEGORIES[int(s["cat_id"])]]
                st["entropy"].append(float(entropy[j]))
                st["max_p"].append(float(max_p[j]))
                st["deform"].append(float(deform[j]))
                st["spread"].append(_rms(nocs[j]) / max(_rms(s["nocs"]), 1e-9))
                st["error"].append(float(np.linalg.norm(nocs[j] - s["nocs"], axis=1).mean()))
                est = recover_pose(nocs[j], s["points"], s["raw_choose"], recon[j], rng)
                st["scale"].append(est.scale / float(s["scale"]))
                truth = s["nocs"].std(0)
                for ax, name in enumerate("xyz"):
                    st["s" + name].append(float(nocs[j][:, ax].std() / max(truth[ax], 1e-9)))
                true = similarity_matrix(1.0, s["rotation"], np.zeros(3))[None]  # (1, 4, 4)
                # symmetric: the angle between the y axes; not: the full rotation angle
                (up, _), (rot, _) = pose_errors(np.repeat(est.sRT[None], 2, 0), np.repeat(true, 2, 0),
                                                np.array([True, False]))
                st["up"].append(float(up))
                st["rot"].append(float(rot))
                keep = unique_valid_rows(nocs[j], s["points"], s["raw_choose"])
                res = ransac_umeyama(nocs[j][keep], s["points"][keep], np.random.default_rng(0))
                if res.ok:
                    inl = keep[res.inliers]
                    R_axes = _axis_scaled_rotation(nocs[j][inl], s["points"][inl].astype(np.float64), res.rotation)
                    axes = similarity_matrix(1.0, R_axes, np.zeros(3))[None]
                    st["up_axes"].append(float(pose_errors(axes, true, np.array([True]))[0, 0]))
    print(f"{run}, {source.name} {args.split or cfg.eval.split}, {len(ds)} frames; uniform rows have entropy "
          f"log {priors.shape[1]} = {np.log(priors.shape[1]):.2f}\n")
    print("| category | instances | entropy | max A | spread | NOCS error | Umeyama scale / true | mean abs D | "
          "spread x / y / z | up-axis error: Umeyama / per-axis scales | rotation error |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for c in CATEGORIES:
        st = stats.get(c)
        if not st:
            continue
        print(f"| {c} | {len(st['entropy'])} | {np.mean(st['entropy']):.2f} | {np.mean(st['max_p']):.3f} | "
              f"{np.median(st['spread']):.2f} | {np.median(st['error']):.3f} | {np.median(st['scale']):.2f} | "
              f"{np.mean(st['deform']):.1e} | {np.median(st['sx']):.2f} / {np.median(st['sy']):.2f} / "
              f"{np.median(st['sz']):.2f} | {np.median(st['up']):.1f} / {np.median(st['up_axes']):.1f} | "
              f"{np.median(st['rot']):.1f} |")


if __name__ == "__main__":
    main()
