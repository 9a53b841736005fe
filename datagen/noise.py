"""Depth-sensor noise: a structured-light (Kinect-v1 / RealSense-like) model of the written depth.

Applied to the exact rendered depth (metres, 0 = no reading); the labels and the NOCS map stay
exact. The model, in order:

1. Pixel shifts: each pixel reads the depth at its position plus a Gaussian offset
   (``shift_sigma`` px, nearest sample), which frays object boundaries as a real sensor's
   correlation window does.
2. Edge dropout: pixels next to a depth discontinuity (a neighbour's depth differs by more than
   ``edge_threshold`` times the pixel's) lose their reading with probability ``edge_dropout``.
3. Disparity quantisation: depth z becomes disparity d = b f / z (baseline b, focal f in px),
   gets Gaussian noise (``disparity_sigma`` px), is rounded to ``disparity_step`` px and turned back
   into depth, so the error grows with z^2 like a real stereo/structured-light sensor's.
4. Missing readings: readings outside ``depth_range`` and a random fraction ``missing`` of pixels
   become 0.

All randomness comes from the generator passed in (per frame: scene.frame_rng(..., STREAM_NOISE)).
"""

from __future__ import annotations

import cv2
import numpy as np


def apply_depth_noise(depth: np.ndarray, fx: float, cfg, rng: np.random.Generator) -> np.ndarray:
    """Noisy depth (H, W) float32 metres (0 = no reading) from exact ``depth`` (H, W) metres.

    cfg: a NoiseConfig (its ``enabled`` flag is the caller's business).
    """
    depth = np.asarray(depth)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth must be (H, W) float metres, got {depth.shape} {depth.dtype}")
    if fx <= 0:
        raise ValueError(f"fx must be > 0, got {fx}")
    h, w = depth.shape
    z = depth.astype(np.float32)

    # 1. pixel shifts
    if cfg.shift_sigma > 0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        map_x = xx + rng.normal(0.0, cfg.shift_sigma, (h, w)).astype(np.float32)
        map_y = yy + rng.normal(0.0, cfg.shift_sigma, (h, w)).astype(np.float32)
        z = cv2.remap(z, map_x, map_y, interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)

    # 2. edge dropout
    if cfg.edge_dropout > 0:
        edge = np.zeros((h, w), dtype=bool)
        valid = z > 0
        for axis in (0, 1):
            a = z
            b = np.roll(z, 1, axis=axis)
            jump = np.abs(a - b) > cfg.edge_threshold * np.maximum(a, b)
            jump |= valid != np.roll(valid, 1, axis=axis)
            if axis == 0:
                jump[0, :] = False
            else:
                jump[:, 0] = False
            edge |= jump | np.roll(jump, -1, axis=axis)
        drop = edge & (rng.random((h, w)) < cfg.edge_dropout)
        z = np.where(drop, 0.0, z).astype(np.float32)

    # 3. disparity noise and quantisation
    valid = z > 0
    bf = cfg.baseline * fx
    disp = np.zeros_like(z)
    disp[valid] = bf / z[valid]
    if cfg.disparity_sigma > 0:
        disp = disp + rng.normal(0.0, cfg.disparity_sigma, (h, w)).astype(np.float32)
    if cfg.disparity_step > 0:
        disp = np.round(disp / cfg.disparity_step) * cfg.disparity_step
    ok = valid & (disp > 0)
    out = np.zeros_like(z)
    out[ok] = bf / disp[ok]

    # 4. missing readings
    lo, hi = cfg.depth_range
    out[(out < lo) | (out > hi)] = 0.0
    if cfg.missing > 0:
        out[rng.random((h, w)) < cfg.missing] = 0.0
    return out.astype(np.float32)
