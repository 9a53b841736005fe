"""How many support planes the depth detector's border rule rejects over every frame of a dataset's splits.

    .venv/bin/python bench/plane_rule.py --root data/default --borders 2 [--splits train val]

For each frame: the detector's segments (``pipelines.detection.segments.depth_segments``, its RANSAC seeded as
in training) with ``segments.plane_borders`` 0 and with ``--borders``; a plane found by the first and not by the
second is rejected. The segment settings are configs/bench.yaml's (the demo's are the same).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipelines.config import load_pipeline_config  # noqa: E402
from pipelines.data.frames import open_source  # noqa: E402
from pipelines.detection.depth_detector import frame_segments, read_rgbd  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="a rendered dataset")
    ap.add_argument("--borders", type=int, default=2)
    ap.add_argument("--splits", nargs="+", default=["val"])
    ap.add_argument("--config", default="configs/bench.yaml")
    args = ap.parse_args()
    dc = load_pipeline_config(args.config).detector
    without = dataclasses.replace(dc, segments=dataclasses.replace(dc.segments, plane_borders=0))
    ruled = dataclasses.replace(dc, segments=dataclasses.replace(dc.segments, plane_borders=args.borders))
    for split in args.splits:
        src = open_source(args.root, split)
        planes = rejected = 0
        for i, prefix in enumerate(src.prefixes):
            depth = read_rgbd(str(src.root / prefix))[1]
            if frame_segments(depth, src.K, without, i).plane is None:
                continue
            planes += 1
            rejected += frame_segments(depth, src.K, ruled, i).plane is None
        print(f"{args.root} {split}: {len(src.prefixes)} frames, {planes} planes, {rejected} rejected by "
              f"{args.borders} borders", flush=True)


if __name__ == "__main__":
    main()
