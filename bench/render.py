"""Rendering throughput: complete NOCS frames per second at 640 x 480 with the default scene.

    .venv/bin/python bench/render.py                       # 100 frames, 1 process and --workers 2
    .venv/bin/python bench/render.py --frames 200 --workers 1 2 4 --meshes data/meshes

Renders the train split of configs/default.yaml (its `data:` section, CAMERA intrinsics, room
backgrounds, 3-10 objects + distractors) with ``datagen.shard_writer.render_shard`` into a fresh folder
per run, so every frame is rendered and written (all files, atomically). frames/s is end to end:
frames / wall time of render_shard, worker start-up and GL context creation included. CPU per
frame (user + system, this process and its workers) is less sensitive to other load on the
machine: with P free cores, about P / cpu_per_frame frames/s are possible. Stage times are the
per-frame means the workers measured (the manifest's stage_seconds_per_frame).

Without --meshes, a library with --instances instances per category (train split) is generated
into a temporary folder first (not timed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

STAGES = [("scene_sample", "scene sampling (layout + viewpoint)"),
          ("scene_build", "scene build (pyrender nodes)"),
          ("pass_colour", "pass: colour (lit PBR)"),
          ("pass_ids_nocs_depth", "pass: ids + NOCS + depth (flat, one pass)"),
          ("pass_ids_depth", "pass: ids + depth (SEG; uncodable layouts)"),
          ("pass_nocs", "pass: NOCS (flat vertex colours)"),
          ("pass_silhouettes", "pass: silhouettes (visib.)"),
          ("compose_noise", "compose + noise"),
          ("labels", "labels + gt_info"),
          ("encode", "encoding (PNG, pickle)"),
          ("write", "writing (temp + rename)")]


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children (the workers)."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def montage(root: Path, frames: list[int], path: Path, tile: tuple[int, int] = (256, 192)) -> None:
    """Rows of colour | depth | mask | NOCS for the given train frames, as a palette PNG."""
    import cv2
    import numpy as np
    from PIL import Image

    from datagen import nocs_io

    rows = []
    palette = np.random.default_rng(3).integers(40, 256, (256, 3)).astype(np.uint8)
    palette[255] = 0
    for i in frames:
        prefix = nocs_io.frame_prefix(root, "train", i)
        f = nocs_io.load_frame(prefix)
        d = f.depth_mm.astype(np.float32) / 1000.0
        dn = np.clip((d - 0.3) / 2.7, 0, 1)
        depth = cv2.applyColorMap((255 * (1 - dn)).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1]
        depth[f.depth_mm == 0] = 0
        coord = nocs_io.read_color(f"{prefix}_coord.png")  # the stored RGB encoding, as it looks
        tiles = [f.color, depth, palette[f.mask], coord]
        rows.append(np.concatenate([cv2.resize(t, tile, interpolation=cv2.INTER_AREA) for t in tiles], 1))
    img = Image.fromarray(np.concatenate(rows, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, optimize=True)
    if path.stat().st_size > 480 * 1024:  # keep the asset small: 256 colours, dithered
        img.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.FLOYDSTEINBERG).save(
            path, optimize=True)
    print(f"montage: {path} ({path.stat().st_size // 1024} KB; rows: train frames {frames}; "
          f"columns: colour, depth, mask, NOCS)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(REPO / "configs" / "default.yaml"))
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--workers", type=int, nargs="+", default=sorted({1, os.cpu_count() or 1}),
                   help="worker counts to time (default: 1 process and all cores)")
    p.add_argument("--meshes", default=None, help="an existing mesh library (default: generate one)")
    p.add_argument("--instances", type=int, default=8, help="instances per category when generating")
    p.add_argument("--json", default=None, help="also write the results here")
    p.add_argument("--montage", default=None, help="also save a PNG montage of frames of the first run here")
    p.add_argument("--no-record", action="store_true", help="do not append the rows to BENCHMARKS.md")
    args = p.parse_args(argv)

    from datagen.dataset_config import load_dataset_config
    from datagen.shard_writer import render_shard

    cfg = load_dataset_config(args.config)
    with tempfile.TemporaryDirectory(prefix="bench-render-") as tmp:
        meshes = args.meshes
        if meshes is None:
            from datagen.library_cli import make_meshes

            meshes = str(Path(tmp) / "meshes")
            t = time.perf_counter()
            make_meshes(category="all", split="train", count=args.instances, out=meshes, seed=0,
                        progress=False)
            print(f"library: {args.instances} train instances per category "
                  f"in {time.perf_counter() - t:.1f} s")
        cfg = dataclasses.replace(cfg, meshes=meshes)
        c = cfg.camera
        print(f"config: {args.config} (train split), {c.width} x {c.height}, fx {c.fx}, "
              f"{cfg.scene.min_objects}-{cfg.scene.max_objects} objects + {cfg.scene.min_distractors}-"
              f"{cfg.scene.max_distractors} distractors, background {cfg.background.mode}, "
              f"{args.frames} frames per run")
        print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
              f"load average {os.getloadavg()[0]:.2f}")
        results = []
        for k in args.workers:
            out = Path(tmp) / f"out-w{k}"
            cpu0 = _cpu_seconds()
            t = time.perf_counter()
            manifest = render_shard(cfg, shard=0, num_shards=1, out=out, frames=args.frames, workers=k,
                                    split="train")[0]
            wall = time.perf_counter() - t
            cpu = _cpu_seconds() - cpu0
            files = sum(1 for _ in out.rglob("*_label.pkl"))
            size = sum(f.stat().st_size for f in (out / "train").rglob("*") if f.is_file())
            results.append({"workers": k, "frames": files, "seconds": round(wall, 3),
                            "frames_per_second": round(files / wall, 3),
                            "cpu_seconds_per_frame": round(cpu / files, 4),
                            "mb_per_frame": round(size / files / 2**20, 3),
                            "stage_ms": {s: round(1000 * v, 2)
                                         for s, v in manifest["stage_seconds_per_frame"].items()}})
            print(f"--workers {k}: {files} frames in {wall:.2f} s = {files / wall:.2f} frames/s; "
                  f"CPU {cpu / files * 1000:.0f} ms per frame (all processes); "
                  f"{size / files / 2**20:.2f} MB per frame; load average now {os.getloadavg()[0]:.2f}")
            if args.montage and k == args.workers[0]:
                montage(out, [i for i in (0, 14, 27, 41) if i < files], Path(args.montage))
        print("\nper-frame stage times (ms, mean over the frames; a worker's own clock):")
        print(f"{'stage':44s}" + "".join(f"{'w=' + str(r['workers']):>10s}" for r in results))
        for key, name in STAGES:
            if not any(key in r["stage_ms"] for r in results):
                continue  # e.g. the two-pass fallback, where every layout took the merged pass
            print(f"{name:44s}" + "".join(f"{r['stage_ms'].get(key, 0):10.1f}" for r in results))
        print(f"{'sum':44s}" + "".join(f"{sum(r['stage_ms'].values()):10.1f}" for r in results))
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    if not args.no_record:
        from bench.record import append_row, load_note

        names = dict(STAGES)
        for r in results:
            slow = max(r["stage_ms"], key=r["stage_ms"].get)
            append_row("render", ["processes", "frames", "frames/s", "CPU ms / frame", "stage ms / frame (sum)",
                                  "slowest stage", "load"],
                       [r["workers"], r["frames"], f"{r['frames_per_second']:.2f}",
                        f"{1000 * r['cpu_seconds_per_frame']:.0f}", f"{sum(r['stage_ms'].values()):.0f}",
                        f"{names.get(slow, slow)} {r['stage_ms'][slow]:.0f} ms", load_note()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
