"""Training throughput by input path: frames decoded per sample vs the instance cache, same run.

    .venv/bin/python bench/input_path.py           # configs/default.yaml, 2 epochs of 40 steps per setting

Each setting trains `pipeline train` for 2 epochs of --iters steps (no validation, no time budget)
into a fresh run folder; samples/s is the second epoch's row of train_log.csv (data loading
included). The cache is built before the first cached setting and not timed (its build time is
printed). Settings: the files with 1 loader worker (the demo before the cache), the cache with 1
worker and with none (samples built in the training process), and 2 torchrun processes on the cache
with no workers. Prints a markdown table and appends a history row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.record import append_row, load_note  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--iters", type=int, default=40, help="global steps per epoch")
    ap.add_argument("--out", default="runs/bench-input", help="scratch run folders and the cache go under here")
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()

    from pipelines.config import load_pipeline_config
    from pipelines.data.instance_cache import ensure_cache
    from pipelines.data.prepare import ensure_dataset, ensure_meshes, ensure_priors
    from pipelines.data.sources import train_sources

    cache_dir = Path(args.out) / "cache"
    sets = ["train.epochs=2", f"train.iters_per_epoch={args.iters}", "train.val_frames=0", "train.time_budget_min=0",
            f"train.cache_dir={cache_dir}"]
    cfg = load_pipeline_config(args.config, sets)
    ensure_meshes(cfg)
    ensure_priors(cfg)
    ensure_dataset(cfg, workers=os.cpu_count() or 1)
    shutil.rmtree(cache_dir, ignore_errors=True)
    t = time.perf_counter()
    cache = ensure_cache(train_sources(cfg), cfg.model.img_size, cache_dir, workers=1, progress=False)
    build_s = time.perf_counter() - t
    size_mb = sum(p.stat().st_size for p in cache.folder.iterdir()) / 2**20
    print(f"cache: {cache.info['instances']} instances of {cache.info['frames']} frames, {size_mb:.0f} MB, "
          f"built in {build_s:.1f} s", flush=True)
    bin_dir = Path(sys.executable).parent
    one = [str(bin_dir / "pipeline"), "train"]
    two = [str(bin_dir / "torchrun"), "--standalone", "--nproc-per-node=2", "-m", "pipelines.cli", "train"]
    settings = [
        ("files, 1 loader worker", one, ["train.instance_cache=false", "train.workers=1"]),
        ("cache, 1 loader worker", one, ["train.instance_cache=true", "train.workers=1"]),
        ("cache, no loader workers", one, ["train.instance_cache=true", "train.workers=0"]),
        ("cache, 2 processes (torchrun), no workers", two, ["train.instance_cache=true", "train.workers=0"]),
    ]
    rows = []
    for k, (name, cmd, more) in enumerate(settings):
        out = Path(args.out) / f"setting{k}"
        shutil.rmtree(out, ignore_errors=True)
        full = [*cmd, "--config", args.config, "--out", str(out), *[f"--set={s}" for s in (*sets, *more)]]
        proc = subprocess.run(full, cwd=REPO, env=dict(os.environ, OMP_NUM_THREADS="1") if cmd is two else None,
                              capture_output=True, text=True)
        if proc.returncode:
            sys.exit(f"failed: {' '.join(full)}\n{proc.stderr[-3000:]}")
        log = list(csv.DictReader((out / "train_log.csv").open()))
        rows.append((name, float(log[-1]["samples_per_s"])))
        print(f"{name}: {rows[-1][1]:.2f} samples/s", flush=True)
    base = rows[0][1]
    print(f"\n| input path | samples/s | vs files |  ({args.config}, {load_note()})")
    print("|---|---|---|")
    for name, sps in rows:
        print(f"| {name} | {sps:.2f} | {sps / base:.2f} x |")
    if not args.no_record:
        append_row("input-path", ["config", "cache", *[r[0] + " samples/s" for r in rows], "load"],
                   [args.config, f"{cache.info['instances']} instances, {size_mb:.0f} MB, {build_s:.0f} s",
                    *[f"{r[1]:.2f} ({r[1] / base:.2f} x)" for r in rows], load_note()])


if __name__ == "__main__":
    main()
