"""Writes a dataset split's ground-truth masks as detections in SPD's layout (score 1), for
`pipeline predict --masks DIR` or `eval.masks: detections`: the pose stage without the detector's errors.

    .venv/bin/python bench/gt_detections.py --root data/default --split val --out /tmp/gt_masks [--frames 0 7]

One ``results_<split>_<scene>_<frame>.pkl`` per frame (``pipelines.data.frames.detections_path``): the
frame's category instances (masks (H, W, K) bool, class ids, boxes [y1, x1, y2, x2], scores 1).
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common.fileio import atomic_write_bytes  # noqa: E402
from pipelines.data.frames import detections_path, open_source  # noqa: E402
from pipelines.detection.data import frame_instances  # noqa: E402


def gt_detections(prefix: str) -> dict[str, np.ndarray]:
    """The frame's category instances (``frame_instances``) as an SPD-layout detections dict, score 1."""
    inst = frame_instances(prefix)
    rois = []
    for m in inst.masks:
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        rois.append([rows[0], cols[0], rows[-1] + 1, cols[-1] + 1])
    return {"rois": np.asarray(rois, np.int32).reshape(-1, 4), "class_ids": inst.class_ids.astype(np.int32),
            "scores": np.ones(len(inst.ids), np.float32), "masks": inst.masks.transpose(1, 2, 0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", required=True, help="dataset root (NOCS layout)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--out", required=True, help="folder for the detections")
    ap.add_argument("--frames", type=int, nargs="*", default=None, help="frame indices (default: all)")
    args = ap.parse_args()
    source = open_source(args.root, args.split)
    picked = range(len(source.prefixes)) if args.frames is None else args.frames
    for k in picked:
        prefix = source.prefixes[k]
        det = gt_detections(str(source.root / prefix))
        atomic_write_bytes(detections_path(args.out, prefix), pickle.dumps(det, protocol=2))
    print(f"{len(picked)} frames of {source.root} ({args.split}) written to {args.out}")


if __name__ == "__main__":
    main()
