"""Composes assets/report.png from a run folder: two box images over two AP plots.

    .venv/bin/python bench/report_montage.py runs/default [--boxes 0 1] [--out assets/report.png]

Each tile is scaled to --width pixels; the boxes images come from the run's boxes_<i>.png
(ground truth green, prediction red), the plots from ap_iou.png and ap_rotation.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common.fileio import atomic_write  # noqa: E402


def _tile(path: Path, width: int) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        sys.exit(f"error: cannot read {path}")
    h = round(img.shape[0] * width / img.shape[1])
    return cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA)


def _row(tiles: list[np.ndarray]) -> np.ndarray:
    h = max(t.shape[0] for t in tiles)
    padded = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0)), constant_values=255) for t in tiles]
    return np.concatenate(padded, axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run folder written by `pipeline run train-eval` or `pipeline eval`")
    ap.add_argument("--boxes", type=int, nargs=2, default=(0, 1), help="which boxes_<i>.png to show")
    ap.add_argument("--out", default="assets/report.png")
    ap.add_argument("--width", type=int, default=480, help="width of each tile in pixels")
    args = ap.parse_args()
    run = Path(args.run)
    top = _row([_tile(run / f"boxes_{i}.png", args.width) for i in args.boxes])
    bottom = _row([_tile(run / name, args.width) for name in ("ap_iou.png", "ap_rotation.png")])
    montage = np.concatenate([top, bottom], axis=0)
    out = Path(args.out)
    atomic_write(out, lambda p: cv2.imwrite(str(p), montage) or sys.exit(f"error: cannot write {out}"))
    print(f"wrote {out} ({montage.shape[1]} x {montage.shape[0]})")


if __name__ == "__main__":
    main()
