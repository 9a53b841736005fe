"""How many objects the depth detector's segments find: the share of ground-truth instances that one segment
covers at mask IoU >= 0.5, and the frames with a support plane, for segment settings side by side.

    .venv/bin/python bench/segment_recall.py --root data/default [--split val] [--frames 100] [--set fill_holes=0 ...]

Each ``--set KEY=VALUE`` (a key of ``detector.segments``) is one more row beside the defaults'; the segments
are the proposals before the classifier (pipelines/detection/segments.py), unions left out.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pipelines.config import SegmentConfig  # noqa: E402
from pipelines.data.frames import open_source  # noqa: E402
from pipelines.detection.data import frame_instances  # noqa: E402
from pipelines.detection.depth_detector import read_rgbd  # noqa: E402
from pipelines.detection.segments import depth_segments  # noqa: E402


def recall(root: str, split: str, frames: int, params: SegmentConfig) -> tuple[int, int, int, int]:
    """(instances covered, instances, frames with a plane, frames) over the first ``frames`` of a split."""
    src = open_source(root, split)
    hit = total = planes = 0
    prefixes = src.prefixes[:frames] if frames else src.prefixes
    for pre in prefixes:
        _, depth = read_rgbd(str(src.root / pre))
        seg = depth_segments(depth, src.K, params, np.random.default_rng(0))
        planes += seg.plane is not None
        singles = seg.masks[: seg.n_single]
        for m in frame_instances(str(src.root / pre)).masks:
            total += 1
            if len(singles):
                iou = (singles & m).sum((1, 2)) / np.maximum((singles | m).sum((1, 2)), 1)
                hit += bool(iou.max() >= 0.5)
    return hit, total, planes, len(prefixes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="a rendered dataset (or any synthetic-layout folder)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--frames", type=int, default=100, help="the split's first N frames (0: all)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a detector.segments key for one more row, e.g. fill_holes=0")
    args = ap.parse_args()
    rows = {"defaults": SegmentConfig()}
    for item in args.set:
        key, _, value = item.partition("=")
        rows[item] = dataclasses.replace(SegmentConfig(), **{key: yaml.safe_load(value)})
    print(f"{args.root} {args.split}: segments covering an instance at mask IoU >= 0.5\n")
    print("| segments | instances found | frames with a support plane |\n|---|---|---|")
    for name, params in rows.items():
        hit, total, planes, n = recall(args.root, args.split, args.frames, params)
        print(f"| {name} | {hit} / {total} ({100 * hit / max(total, 1):.1f} %) | {planes} / {n} |", flush=True)


if __name__ == "__main__":
    main()
