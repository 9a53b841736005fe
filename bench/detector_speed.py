"""Training-step time of a config's Mask R-CNN on its rendered frames, fp32 against bf16 autocast, same run.

    .venv/bin/python bench/detector_speed.py                       # configs/default.yaml's detector
    .venv/bin/python bench/detector_speed.py --config configs/bench.yaml --steps 8 --set detector.fpn_channels=256

A step = loading a batch (decode, scale, jitter, flip; in this process), forward with the losses,
backward and the optimiser step; the first step is a warm-up. Prints a markdown row per precision
and appends history rows to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.record import append_row, load_note  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.yaml")
    ap.add_argument("--steps", type=int, default=6, help="timed steps per precision (after one warm-up)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()

    import torch

    from pipelines.config import load_pipeline_config
    from pipelines.data.sources import train_sources
    from pipelines.detection.data import DetectionDataset, collate
    from pipelines.detection.model import build_detector, use_autocast
    from pipelines.detection.train import _optimizer

    cfg = load_pipeline_config(args.config, args.set)
    dc = cfg.detector
    if dc is None:
        sys.exit(f"{args.config} has no detector: section")
    ds = DetectionDataset(train_sources(cfg), dc, seed=0)
    rows = []
    for name, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
        torch.manual_seed(0)
        net = use_autocast(build_detector(dc), dtype, "cpu").train()
        opt = _optimizer(net, dc)
        times = []
        for i in range(args.steps + 1):
            t = time.perf_counter()
            imgs, targets, _ = collate([ds[dc.batch_size * i + k] for k in range(dc.batch_size)])
            loss = sum(net(imgs, targets).values())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            times.append(time.perf_counter() - t)
        s = sorted(times[1:])[len(times[1:]) // 2]
        rows.append((name, s))
        print(f"| {dc.backbone}-FPN {dc.fpn_channels} ch, {dc.width} x {dc.height}, batch {dc.batch_size} | {name} | "
              f"{s:.2f} s/step | {dc.batch_size / s:.2f} images/s |", flush=True)
    ratio = rows[0][1] / rows[1][1]
    print(f"bf16 / fp32 speed-up: {ratio:.2f}x ({torch.get_num_threads()} threads, {load_note()})")
    if not args.no_record:
        for name, s in rows:
            append_row("detector-speed", ["config", "detector", "precision", "s / step", "images/s", "threads", "load"],
                       [args.config, f"{dc.backbone}-FPN {dc.fpn_channels} ch, {dc.width} x {dc.height}, "
                        f"batch {dc.batch_size}", name, f"{s:.2f}", f"{dc.batch_size / s:.2f}",
                        torch.get_num_threads(), load_note()])


if __name__ == "__main__":
    main()
