"""Pose-network training throughput with 1 and 2 processes (torchrun, gloo) on this machine, same run.

    .venv/bin/python bench/ddp.py                     # configs/default.yaml's model and frames (rendered if missing)
    .venv/bin/python bench/ddp.py --iters 60 --set train.batch_size=32

Each setting trains `pipeline train` for 2 epochs of --iters global steps of the config's global batch
(no validation, no time budget) into a fresh run folder; samples/s is the second epoch's row of
train_log.csv (the first pays start-up), i.e. global samples over the epoch's wall time, data loading
included. Settings: 1 process (torch's threads), with the config's loader workers and with none
(samples built in the training process); 2 processes under torchrun (one thread each, as torchrun
sets), with the config's workers each and with none.
Prints a markdown table and appends history rows to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.record import append_row, load_note  # noqa: E402


def run(cmd: list[str], env: dict) -> None:
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if proc.returncode:
        sys.exit(f"failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr[-3000:]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--iters", type=int, default=40, help="global steps per epoch")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    ap.add_argument("--out", default="runs/bench-ddp", help="scratch run folders go under here")
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()

    from pipelines.config import load_pipeline_config
    from pipelines.data.prepare import ensure_dataset, ensure_meshes, ensure_priors

    sets = [*args.set, "train.epochs=2", f"train.iters_per_epoch={args.iters}", "train.val_frames=0",
            "train.time_budget_min=0"]
    cfg = load_pipeline_config(args.config, sets)
    ensure_meshes(cfg)
    ensure_priors(cfg)
    ensure_dataset(cfg, workers=os.cpu_count() or 1)
    bin_dir = Path(sys.executable).parent
    flags = [f"--set={s}" for s in sets]
    settings = [
        ("1 process", [str(bin_dir / "pipeline"), "train"], {}),
        ("1 process, no loader workers", [str(bin_dir / "pipeline"), "train"], {}),
        ("2 processes (torchrun, gloo)", [str(bin_dir / "torchrun"), "--standalone", "--nproc-per-node=2", "-m",
                                          "pipelines.cli", "train"], {"OMP_NUM_THREADS": "1"}),
        ("2 processes, no loader workers", [str(bin_dir / "torchrun"), "--standalone", "--nproc-per-node=2", "-m",
                                            "pipelines.cli", "train"], {"OMP_NUM_THREADS": "1"}),
    ]
    rows = []
    for k, (name, cmd, extra) in enumerate(settings):
        out = Path(args.out) / f"setting{k}"
        shutil.rmtree(out, ignore_errors=True)
        more = ["--set=train.workers=0"] if "no loader" in name else []
        env = dict(os.environ, **extra)
        run([*cmd, "--config", args.config, "--out", str(out), *flags, *more], env)
        log = list(csv.DictReader((out / "train_log.csv").open()))
        rows.append((name, float(log[-1]["samples_per_s"]), float(log[-1]["seconds"])))
        print(f"{name}: {rows[-1][1]:.2f} samples/s", flush=True)
    base = rows[0][1]
    b = cfg.train.batch_size
    print(f"\n| setting | samples/s | vs 1 process |  (global batch {b}, {args.iters} steps per epoch, {load_note()})")
    print("|---|---|---|")
    for name, sps, _ in rows:
        print(f"| {name} | {sps:.2f} | {sps / base:.2f} x |")
    if not args.no_record:
        append_row("ddp", ["config", "global batch", *[r[0] + " samples/s" for r in rows], "load"],
                   [args.config + (" " + " ".join(args.set) if args.set else ""), b,
                    *[f"{r[1]:.2f} ({r[1] / base:.2f} x)" for r in rows], load_note()])


if __name__ == "__main__":
    main()
