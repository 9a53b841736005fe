"""Accuracy on unseen synthetic instances: the lite 6D-ViT and the SPD baseline, same wall-clock budget.

    .venv/bin/python bench/accuracy.py                          # configs/bench.yaml, 60 min each, at once
    .venv/bin/python bench/accuracy.py --budget-min 10 --frames-scale 0.2   # a quick look
    .venv/bin/python bench/accuracy.py --sequential             # one after the other, all threads each

Steps: the config's meshes, priors and frames (rendered with every core; complete ones are
skipped), then one `pipeline run train-eval` per network in its own process: by default both at
once, each with one torch thread and one loader worker, so each has one of the two cores for the
same wall-clock budget. Each run trains until its budget ends, then `pipeline eval` scores the
whole eval split (unseen instances). Every run resumes if the script is started again.

Output: runs/bench-<net>/ (the usual report), runs/bench-<net>.log, and from this script the
paper-style table (published and corrected IoU), per-category 3D50 / 10°5cm, the Chamfer table and
the learning curves (assets/bench_curves.png), printed as markdown and appended as history rows
to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.record import append_row, load_note  # noqa: E402

NETWORKS = {  # name -> config overrides
    "6dvit": [],
    "spd": ["model.rgb=psp", "model.point=mlp"],
}
KEYS = ("3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")
HEADERS = ("3D50", "3D75", "5°2cm", "5°5cm", "10°2cm", "10°5cm", "10°10cm")
CATS = ("bottle", "bowl", "camera", "can", "laptop", "mug")


def prepare(config: str, overrides: list[str]) -> None:
    """Meshes, priors and frames of the benchmark, before the timed runs start."""
    from pipelines.config import load_pipeline_config
    from pipelines.console import stage
    from pipelines.data.prepare import ensure_dataset, ensure_meshes, ensure_priors

    cfg = load_pipeline_config(config, overrides)
    t = time.perf_counter()
    ensure_meshes(cfg)
    ensure_priors(cfg)
    stage(f"meshes and priors ready in {time.perf_counter() - t:.0f} s")
    t = time.perf_counter()
    ensure_dataset(cfg, workers=os.cpu_count() or 1)
    stage(f"frames ready in {time.perf_counter() - t:.0f} s: {cfg.dataset_root}")
    if cfg.train.instance_cache:  # once, with every core, not twice at once inside the timed runs
        from pipelines.data.instance_cache import ensure_cache
        from pipelines.data.sources import train_sources

        t = time.perf_counter()
        ensure_cache(train_sources(cfg), cfg.model.img_size, cfg.train.cache_dir, workers=os.cpu_count() or 1)
        stage(f"instance cache ready in {time.perf_counter() - t:.0f} s")


def launch(config: str, net: str, overrides: list[str], sequential: bool) -> subprocess.Popen:
    name = f"bench-{net}"
    # the pose networks alone, on ground-truth masks: bench/detection.py trains the config's detector
    sets = [f"name={name}", "detector=null", *overrides, *NETWORKS[net]]
    if sequential:
        sets += ["train.threads=0", f"train.workers={max(1, (os.cpu_count() or 2) // 2)}"]
    cmd = [str(REPO / ".venv" / "bin" / "pipeline"), "run", "train-eval", "--config", config,
           "--out", str(REPO / "runs" / name)]
    for s in sets:
        cmd += ["--set", s]
    log = (REPO / "runs" / f"{name}.log").open("a")
    print(f"[{time.strftime('%H:%M:%S')}] {name}: {' '.join(cmd[1:])} (log runs/{name}.log)", flush=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1", TQDM_DISABLE="1")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env)


def read_run(net: str) -> dict:
    d = REPO / "runs" / f"bench-{net}"
    metrics = json.loads((d / "metrics.json").read_text())
    log = list(csv.DictReader((d / "train_log.csv").open()))
    return {"metrics": metrics, "log": log}


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def tables(runs: dict[str, dict]) -> str:
    out = ["| network (ours: synthetic, unseen instances) | IoU | " + " | ".join(HEADERS) + " |",
           "|---|---|" + "---|" * len(KEYS)]
    for r in runs.values():
        m = r["metrics"]
        for formula in ("published", "corrected"):
            out.append(f"| {m['run']['model']} | {formula} | " + " | ".join(_pct(m[formula][k]) for k in KEYS) + " |")
    out += ["", "| network | " + " | ".join(f"{c} 3D50 / 10°5cm" for c in CATS) + " |",
            "|---|" + "---|" * len(CATS)]
    for r in runs.values():
        pc = r["metrics"]["per_class"]
        out.append(f"| {r['metrics']['run']['model']} | " + " | ".join(
            f"{_pct(pc[c]['3D50'])} / {_pct(pc[c]['10deg5cm'])}" if c in pc else "-" for c in CATS) + " |")
    out += ["", "| Chamfer x 1e-3 | " + " | ".join(CATS) + " | mean |", "|---|" + "---|" * (len(CATS) + 1)]
    for r in runs.values():
        cd = r["metrics"]["chamfer_x1e3"]
        out.append(f"| {r['metrics']['run']['model']} | " + " | ".join(
            f"{cd[c]:.2f}" if cd.get(c) is not None else "-" for c in (*CATS, "mean")) + " |")
    out += ["", "| network | parameters | training minutes | epochs x steps x batch | samples/s | eval instances |",
            "|---|---|---|---|---|---|"]
    for r in runs.values():
        run = r["metrics"]["run"]
        sps = [float(row["samples_per_s"]) for row in r["log"]]
        out.append(f"| {run['model']} | {run['parameters']:,} | {run['train_minutes']:.1f} | "
                   f"{run['epochs']} x {run['train_steps'] // max(run['epochs'], 1)} x {run['batch_size']} | "
                   f"{sum(sps) / max(len(sps), 1):.1f} | {run['eval_instances']} |")
    return "\n".join(out)


def pose_error_table(runs: dict[str, dict]) -> str:
    """Median rotation / translation error and predicted / true scale per category (GT masks: pairs in order)."""
    import numpy as np

    from pipelines.evaluation.results import load_results
    from pipelines.pose.geometry import pose_errors

    out = ["| network | " + " | ".join(f"{c}" for c in CATS) + " |", "|---|" + "---|" * len(CATS)]
    for net, r in runs.items():
        rows = {c: [] for c in range(6)}
        for res in load_results(REPO / "runs" / f"bench-{net}" / "results"):
            if len(res["pred_class_ids"]) != len(res["gt_class_ids"]):
                continue  # detections: no one-to-one pairs
            cls = np.asarray(res["gt_class_ids"]) - 1
            err = pose_errors(res["pred_RTs"], res["gt_RTs"], np.isin(cls, (0, 1, 3)))
            ratio = np.cbrt(np.linalg.det(res["pred_RTs"][:, :3, :3]) / np.linalg.det(res["gt_RTs"][:, :3, :3]))
            for c, e, q in zip(cls, err, ratio):
                rows[int(c)].append((e[0], e[1], q))
        cells = []
        for c in range(6):
            v = np.array(rows[c])
            cells.append("-" if not len(v) else
                         f"{np.median(v[:, 0]):.0f}° / {np.median(v[:, 1]):.1f} cm / x{np.median(v[:, 2]):.2f}")
        out.append(f"| {r['metrics']['run']['model']} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def nocs_error_table(runs: dict[str, dict], n: int = 192) -> str:
    """Mean NOCS error (L2, NOCS units) of the last checkpoint on training-instance and unseen frames.

    Equal errors on both say the model has not overfitted its training instances: what it lacks
    is training, not data. The "zero" column is the error of predicting the origin everywhere.
    """
    import torch

    from model.outputs import nocs_estimate
    from pipelines.checkpoints import load_model
    from pipelines.config import SourceConfig, load_pipeline_config
    from pipelines.data.datasets import TrainDataset, collate
    from pipelines.data.prepare import ensure_priors
    from pipelines.data.sources import resolve_source

    out = ["| network | frames | " + " | ".join(CATS) + " | mean | zero |", "|---|---|" + "---|" * (len(CATS) + 2)]
    for net, r in runs.items():
        d = REPO / "runs" / f"bench-{net}"
        cfg = load_pipeline_config(d / "config.yaml")
        priors, _ = ensure_priors(cfg)
        model, mcfg, _ = load_model(d / "checkpoints" / "last.pt")
        for split, src_cfg in (("train", SourceConfig(kind="synthetic", split="train")), ("val", cfg.eval.source)):
            source = resolve_source(src_cfg, cfg)
            ds = TrainDataset([source], priors, mcfg.img_size, mcfg.n_pts, augment=False, seed=11, length=n)
            err = {c: [] for c in range(6)}
            zero = []
            with torch.inference_mode():
                for b in torch.utils.data.DataLoader(ds, batch_size=32, collate_fn=collate):
                    o = model(b["rgb"], b["points"], b["choose"], b["cat_id"], b["prior"])
                    nocs = nocs_estimate(o, b["prior"])  # (B, N, 3)
                    e = (nocs - b["nocs"]).norm(dim=-1).mean(1)  # (B,)
                    zero += b["nocs"].norm(dim=-1).mean(1).tolist()
                    for c, x in zip(b["cat_id"].tolist(), e.tolist()):
                        err[c].append(x)
            allv = [x for v in err.values() for x in v]
            label = "training instances" if split == "train" else "unseen instances"
            out.append(f"| {r['metrics']['run']['model']} | {label} | " + " | ".join(
                f"{sum(err[c]) / len(err[c]):.3f}" if err[c] else "-" for c in range(6)) +
                f" | {sum(allv) / len(allv):.3f} | {sum(zero) / len(zero):.3f} |")
    return "\n".join(out)


def plot(runs: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), dpi=110)
    for r in runs.values():
        t, rows = 0.0, []
        for row in r["log"]:
            t += float(row["seconds"]) / 60
            rows.append((t, row))
        label = r["metrics"]["run"]["model"]
        x = [m for m, _ in rows]
        axes[0].plot(x, [float(row["cor"]) for _, row in rows], "o-", ms=3, label=label)
        for ax, key in ((axes[1], "val_3D50"), (axes[2], "val_10deg5cm")):
            ax.plot(x, [100 * float(row[key] or 0) for _, row in rows], "o-", ms=3, label=label)
    for ax, title in zip(axes, ("training correspondence loss", "quick validation 3D50 (%)",
                                "quick validation 10°5cm (%)")):
        ax.set_xlabel("training minutes")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    print(f"learning curves: {path}")


def train_and_eval(config: str, nets: list[str], overrides: list[str], sequential: bool) -> list[str]:
    """Prepares the data, then trains and evaluates each network; returns the ones that failed."""
    prepare(config, overrides)
    t0 = time.perf_counter()
    if sequential:
        failed = [n for n in nets if launch(config, n, overrides, True).wait()]
    else:
        procs = {n: launch(config, n, overrides, False) for n in nets}
        failed = [n for n, pr in procs.items() if pr.wait()]
    print(f"[{time.strftime('%H:%M:%S')}] runs done in {(time.perf_counter() - t0) / 60:.1f} min", flush=True)
    return failed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/bench.yaml")
    p.add_argument("--budget-min", type=float, default=None, help="training minutes per network (default: config)")
    p.add_argument("--networks", default="6dvit,spd", help=f"comma-separated, of {', '.join(NETWORKS)}")
    p.add_argument("--sequential", action="store_true", help="one network after the other, all threads each")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")
    p.add_argument("--curves", default="assets/bench_curves.png", help="learning-curve plot")
    p.add_argument("--no-record", action="store_true", help="do not append rows to BENCHMARKS.md")
    p.add_argument("--report-only", action="store_true", help="only the tables, plot and rows of finished runs")
    args = p.parse_args(argv)
    nets = args.networks.split(",")
    bad = [n for n in nets if n not in NETWORKS]
    if bad:
        p.error(f"unknown network {bad[0]!r} (known: {', '.join(NETWORKS)})")
    overrides = list(args.set) + ([f"train.time_budget_min={args.budget_min}"] if args.budget_min else [])
    (REPO / "runs").mkdir(exist_ok=True)
    if not args.report_only:
        failed = train_and_eval(args.config, nets, overrides, args.sequential)
        if failed:
            print(f"error: {', '.join(failed)} failed; see runs/bench-<net>.log", file=sys.stderr)
            return 1
    runs = {n: read_run(n) for n in nets}
    print(tables(runs))
    print("\nmedian rotation error / translation error / predicted over true scale:\n" + pose_error_table(runs))
    print("\nmean NOCS error (L2, NOCS units), last checkpoint:\n" + nocs_error_table(runs))
    plot(runs, REPO / args.curves)
    if not args.no_record:
        for r in runs.values():
            m, run = r["metrics"], r["metrics"]["run"]
            append_row("accuracy", ["network", "training", "published 3D50 / 3D75 / 5°5cm / 10°5cm / 10°10cm",
                                    "corrected 3D50 / 3D75", "Chamfer mean x 1e-3", "eval instances", "load"],
                       [run["model"], f"{run['train_minutes']:.0f} min, {run['train_steps']} x {run['batch_size']}"
                        f"{' (concurrent)' if not args.sequential else ''}",
                        " / ".join(_pct(m["published"][k]) for k in ("3D50", "3D75", "5deg5cm", "10deg5cm",
                                                                      "10deg10cm")),
                        " / ".join(_pct(m["corrected"][k]) for k in ("3D50", "3D75")),
                        f"{m['chamfer_x1e3']['mean']:.2f}", run["eval_instances"], load_note()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
