"""Speed of pose recovery (Umeyama + RANSAC) per instance and of `evaluate-results` per 1000 images.

    .venv/bin/python bench/pose_eval.py                       # defaults below
    .venv/bin/python bench/pose_eval.py --instances 500 --images 1000

Also times `pipeline evaluate-results` as a user runs it, the whole process (start-up and imports included),
over the first 100 of those images: the median of five processes.

Pose: 1024 points per instance (a CAMERA-like box of NOCS points), NOCS noise 0.01 NOCS units,
depth noise 2 mm, 30% outliers (displaced by ~5 cm), identical wrap-padding as in the data loader
(choose indices), timed through ``pipelines.pose.umeyama_ransac.recover_pose``; also the rotation / translation /
scale errors so that a speed-up that breaks accuracy shows. Evaluation: ``--images`` synthetic
results pickles (2..8 GT objects of random classes, noisy predictions, 20% missed, up to 2 false
positives), timed as the CLI does it (load + both IoU formulas + JSON), in-process. Prints a
markdown table; single-threaded numpy is what the 2-core CI machine has, so threads are not pinned.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.record import append_row, load_note  # noqa: E402
from pipelines.evaluation.protocol import evaluate, evaluate_results
from pipelines.evaluation.results import load_results, write_results
from pipelines.pose.umeyama_ransac import recover_pose, umeyama  # noqa: E402

WHOLE_RUNS = 5  # `pipeline evaluate-results` processes timed; their median is reported


def _instance(rng: np.random.Generator, n: int = 1024, outliers: float = 0.3):
    extent = rng.uniform(0.3, 0.9, 3)
    extent /= np.linalg.norm(extent)
    nocs_true = rng.uniform(-0.5, 0.5, (n, 3)) * extent
    s = rng.uniform(0.08, 0.35)
    r = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    t = rng.uniform(-0.3, 0.3, 3) + [0, 0, 1.0]
    pts = s * nocs_true @ r.T + t + rng.normal(0, 0.002, (n, 3))
    bad = rng.random(n) < outliers
    pts[bad] += rng.normal(0, 0.05, (int(bad.sum()), 3))
    nocs = nocs_true + rng.normal(0, 0.01, (n, 3))
    n_unique = int(rng.integers(600, n + 1))  # wrap-padding repeats the first points
    wrap = np.arange(n) % n_unique
    model = nocs_true[rng.choice(n, 1024)]
    return nocs[wrap], pts[wrap], wrap, model, (s, r, t)


def bench_pose(instances: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    data = [_instance(rng) for _ in range(instances)]
    times, rot, trans, scale = [], [], [], []
    fit_rng = np.random.default_rng(seed + 1)
    recover_pose(*data[0][:4], fit_rng)  # warm-up
    for nocs, pts, choose, model, (s, r, t) in data:
        t0 = time.perf_counter()
        est = recover_pose(nocs, pts, choose, model, fit_rng)
        times.append(time.perf_counter() - t0)
        sr = est.sRT[:3, :3] / est.scale
        rot.append(np.degrees(np.arccos(np.clip((np.trace(sr @ r.T) - 1) / 2, -1, 1))))
        trans.append(np.linalg.norm(est.sRT[:3, 3] - t) * 100)
        scale.append(abs(est.scale / s - 1) * 100)
    x, y = data[0][0], data[0][1]
    t0 = time.perf_counter()
    for _ in range(200):
        umeyama(x, y)
    ume = (time.perf_counter() - t0) / 200
    return {"median_ms": 1e3 * statistics.median(times), "mean_ms": 1e3 * statistics.fmean(times),
            "p95_ms": 1e3 * float(np.percentile(times, 95)), "umeyama_ms": 1e3 * ume,
            "rot_deg": float(np.median(rot)), "trans_cm": float(np.median(trans)), "scale_pct": float(np.median(scale))}


def _image(rng: np.random.Generator) -> dict:
    n = int(rng.integers(2, 9))
    cls = rng.integers(1, 7, n)
    rt = np.tile(np.eye(4), (n, 1, 1))
    s = rng.uniform(0.08, 0.35, n)
    rt[:, :3, :3] = s[:, None, None] * Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    rt[:, :3, 3] = rng.uniform(-0.3, 0.3, (n, 3)) + [0, 0, 1.0]
    sc = rng.uniform(0.3, 1.0, (n, 3))
    keep = rng.random(n) > 0.2
    k = int(keep.sum())
    pred = rt[keep].copy()
    pred[:, :3, :3] = pred[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.1, (k, 3))).as_matrix()
    pred[:, :3, 3] += rng.normal(0, 0.015, (k, 3))
    fp = int(rng.integers(0, 3))
    fp_rt = np.tile(np.eye(4), (fp, 1, 1))
    fp_rt[:, :3, :3] *= 0.2
    fp_rt[:, :3, 3] = rng.uniform(-0.3, 0.3, (fp, 3)) + [0, 0, 1.0]
    m = k + fp
    return {"gt_class_ids": cls, "gt_bboxes": np.zeros((n, 4), np.int32), "gt_RTs": rt, "gt_scales": sc,
            "gt_handle_visibility": rng.integers(0, 2, n), "pred_class_ids": np.r_[cls[keep], rng.integers(1, 7, fp)],
            "pred_bboxes": np.zeros((m, 4), np.int32), "pred_scores": rng.random(m),
            "pred_RTs": np.concatenate([pred, fp_rt]),
            "pred_scales": np.concatenate([sc[keep] * rng.uniform(0.9, 1.1, (k, 3)), rng.uniform(0.3, 1.0, (fp, 3))])}


def bench_eval(images: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "results"
        for k in range(images):
            write_results(d / f"results_{k:05d}.pkl", _image(rng))
        t0 = time.perf_counter()
        summary = evaluate_results(d, Path(tmp) / "metrics.json")
        total = time.perf_counter() - t0
        t0 = time.perf_counter()
        results = load_results(d)
        load = time.perf_counter() - t0
        t0 = time.perf_counter()
        evaluate(results, formulas=("published",))
        one = time.perf_counter() - t0
        # the whole command as a user runs it, start-up and imports included, on the first 100 images
        d100 = Path(tmp) / "results100"
        d100.mkdir()
        for p in sorted(d.iterdir())[:100]:
            (d100 / p.name).write_bytes(p.read_bytes())
        cmd = [str(Path(sys.executable).parent / "pipeline"), "evaluate-results", "--results", str(d100),
               "--out", str(Path(tmp) / "metrics100.json")]
        whole = []
        for _ in range(WHOLE_RUNS):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            whole.append(time.perf_counter() - t0)
    return {"total_s": total, "load_s": load, "one_formula_s": one, "mAP": summary,
            "whole_100_s": statistics.median(whole)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=300)
    ap.add_argument("--images", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-record", action="store_true", help="do not append the row to BENCHMARKS.md")
    args = ap.parse_args()
    p = bench_pose(args.instances, args.seed)
    e = bench_eval(args.images, args.seed)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, numpy {np.__version__}")
    print()
    print("| what | time |")
    print("|---|---|")
    print(f"| recover_pose (Umeyama + RANSAC), 1024 pts, 30% outliers, median / mean / p95 | "
          f"{p['median_ms']:.2f} / {p['mean_ms']:.2f} / {p['p95_ms']:.2f} ms per instance |")
    print(f"| umeyama alone, 1024 pts | {p['umeyama_ms']:.3f} ms |")
    print(f"| evaluate-results, {args.images} images (load + published + corrected + JSON) | {e['total_s']:.2f} s |")
    print(f"| of which loading {args.images} pickles | {e['load_s']:.2f} s |")
    print(f"| metrics.evaluate, one formula, {args.images} images | {e['one_formula_s']:.2f} s |")
    print(f"| `pipeline evaluate-results`, 100 images, the whole process (median of {WHOLE_RUNS}) | "
          f"{e['whole_100_s']:.2f} s |")
    print()
    print(f"pose accuracy over {args.instances} instances (median): rotation {p['rot_deg']:.2f} deg, "
          f"translation {p['trans_cm']:.2f} cm, scale {p['scale_pct']:.2f} %")
    m = e["mAP"]["published"]
    print("synthetic-results mAP (published): " + ", ".join(f"{k} {100 * v:.1f}" for k, v in m.items()))
    if not args.no_record:
        append_row("pose-eval", ["recover_pose ms / instance (median / mean / p95)", "umeyama ms",
                                 "evaluate-results s / 1000 images", "median rotation / translation / scale error",
                                 "load"],
                   [f"{p['median_ms']:.2f} / {p['mean_ms']:.2f} / {p['p95_ms']:.2f}", f"{p['umeyama_ms']:.3f}",
                    f"{e['total_s'] * 1000 / args.images:.2f}",
                    f"{p['rot_deg']:.2f} deg / {p['trans_cm']:.2f} cm / {p['scale_pct']:.2f} %", load_note()])
        append_row("evaluate", ["pipeline evaluate-results, 100 images, whole process s (median of 5)",
                                f"in process, {args.images} images, both formulas s", "load"],
                   [f"{e['whole_100_s']:.2f}", f"{e['total_s']:.2f}", load_note()])


if __name__ == "__main__":
    main()
