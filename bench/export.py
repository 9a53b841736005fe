"""BOP and COCO out: `datagen export` frames/s, and `datagen render` with data.output.format nocs / bop / both.

    .venv/bin/python bench/export.py [--frames 60] [--instances 8]

configs/default.yaml's train split (640 x 480, room backgrounds, 3-10 objects), ``--frames`` frames, one process,
from a library of ``--instances`` instances per category made first (not timed). Each render goes into a fresh
folder; the export reads the nocs render. Appends a row to BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--instances", type=int, default=8)
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    from datagen.dataset_config import load_dataset_config
    from datagen.export import export_dataset
    from datagen.library_cli import make_meshes
    from datagen.shard_writer import render_shard

    base = load_dataset_config(REPO / "configs" / "default.yaml")
    rate = {}
    with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
        tmp = Path(tmp)
        make_meshes("all", "train", args.instances, tmp / "meshes", progress=False)
        for fmt in ("nocs", "bop", "both"):
            cfg = dataclasses.replace(base, meshes=str(tmp / "meshes"), splits={"train": base.splits["train"]},
                                      output=dataclasses.replace(base.output, format=fmt))
            t = time.perf_counter()
            render_shard(cfg, 0, 1, tmp / f"render_{fmt}", frames=args.frames)
            rate[f"render {fmt}"] = args.frames / (time.perf_counter() - t)
        for fmt in ("bop", "coco"):
            t = time.perf_counter()
            export_dataset(fmt, tmp / "render_nocs", tmp / f"export_{fmt}", progress=False)
            rate[f"export {fmt}"] = args.frames / (time.perf_counter() - t)
    print(f"{args.frames} frames of configs/default.yaml's train split, one process (frames/s):")
    for k, v in rate.items():
        print(f"  {k:12s} {v:6.2f}")
    if not args.no_record:
        from bench.record import append_row, load_note

        keys = list(rate)
        append_row("export", ["frames", *keys, "note"], [args.frames, *(f"{rate[k]:.2f}" for k in keys), load_note()])


if __name__ == "__main__":
    main()
