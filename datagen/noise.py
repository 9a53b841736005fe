"""Depth-sensor noise: a structured-light (Kinect-v1 / RealSense-like) model of the written depth.

Applied to the exact rendered depth (metres, 0 = no reading); the labels and the NOCS map stay
exact. The model, in order:

0. What the sensor cannot read at all, from the exact scene:
   - the projector's shadow: the projector sits ``baseline`` to the right (+x) of the depth camera,
     so a surface that a nearer one hides from it has no pattern on it and no reading: the band of
     background left of every foreground edge, as wide as the two depths' disparity difference
     (``shadow``). A pixel at column x and depth z meets the projector's image at x - b f / z; it is
     lit when no pixel to its right meets it further left.
   - dark and specular surfaces: pixels darker than ``dark_level`` (luminance of the colour image, in
     [0, 1]) lose their reading with a probability rising linearly to ``dark_dropout`` at black;
     highlights with ``specular_dropout``: pixels brighter than ``specular_level`` and by more than
     ``HIGHLIGHT_RISE`` than the mean of the ``HIGHLIGHT_WINDOW`` px around them (a bright wall is no
     highlight; a glint on a mug is). Needs ``rgb``.
   - thin parts: the pixels of an object that an opening of its mask with a disc ``thin_width`` px
     across removes (a mug's handle, a laptop's edge seen side-on) lose their reading with
     ``thin_dropout``: the sensor's correlation window cannot match them. Needs ``inst``.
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

HIGHLIGHT_WINDOW = 31  # px: the neighbourhood a highlight stands out of
HIGHLIGHT_RISE = 0.1  # luminance above the neighbourhood's mean


def projector_shadow(depth: np.ndarray, bf: float) -> np.ndarray:
    """(H, W) bool: the pixels of ``depth`` (metres, 0 = nothing) that a projector ``bf`` (baseline x focal,
    m px) to the right of the camera does not light, hidden from it by a nearer surface on the same row."""
    h, w = depth.shape
    z = depth.astype(np.float64)
    cols = np.broadcast_to(np.arange(w, dtype=np.float64), (h, w))
    u = np.where(z > 0, cols - bf / np.where(z > 0, z, 1.0), cols)  # (H, W) column in the projector's image
    # the least projector column of the pixels strictly to the right of each pixel
    right = np.minimum.accumulate(u[:, ::-1], axis=1)[:, ::-1]  # min over columns >= x
    right = np.concatenate([right[:, 1:], np.full((h, 1), np.inf)], axis=1)
    return (z > 0) & (u > right)


def thin_parts(inst: np.ndarray, width: int) -> np.ndarray:
    """(H, W) bool: the pixels of each instance (``inst`` > 0 ids; 0 and 255 background) that an opening of its
    mask with a disc ``width`` px across removes."""
    out = np.zeros(inst.shape, dtype=bool)
    if width < 2:
        return out
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (width, width))
    for i in np.unique(inst):
        if i == 0 or i == 255:
            continue
        m = (inst == i).astype(np.uint8)
        out |= (m > 0) & (cv2.morphologyEx(m, cv2.MORPH_OPEN, disc) == 0)
    return out


def unreadable(depth: np.ndarray, fx: float, cfg, rng: np.random.Generator, rgb: np.ndarray | None = None,
               inst: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: step 0 of the model, the pixels with no reading whatever the pattern (see the module)."""
    h, w = depth.shape
    out = np.zeros((h, w), dtype=bool)
    if cfg.shadow:
        out |= projector_shadow(depth, cfg.baseline * fx)
    if rgb is not None and (cfg.dark_dropout > 0 or cfg.specular_dropout > 0):
        if rgb.shape != (h, w, 3):
            raise ValueError(f"rgb must be (H, W, 3) = {(h, w, 3)}, got {rgb.shape}")
        lum = (np.asarray(rgb, np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)) / 255.0  # (H, W)
        p = cfg.dark_dropout * np.clip((cfg.dark_level - lum) / max(cfg.dark_level, 1e-6), 0.0, 1.0)
        around = cv2.blur(lum, (HIGHLIGHT_WINDOW, HIGHLIGHT_WINDOW), borderType=cv2.BORDER_REFLECT)
        p = np.where((lum > cfg.specular_level) & (lum > around + HIGHLIGHT_RISE), cfg.specular_dropout, p)
        out |= rng.random((h, w)) < p
    if inst is not None and cfg.thin_dropout > 0 and cfg.thin_width >= 2:
        if inst.shape != (h, w):
            raise ValueError(f"inst must be (H, W) = {(h, w)}, got {inst.shape}")
        out |= thin_parts(inst, cfg.thin_width) & (rng.random((h, w)) < cfg.thin_dropout)
    return out


def apply_depth_noise(depth: np.ndarray, fx: float, cfg, rng: np.random.Generator, rgb: np.ndarray | None = None,
                      inst: np.ndarray | None = None) -> np.ndarray:
    """Noisy depth (H, W) float32 metres (0 = no reading) from exact ``depth`` (H, W) metres.

    cfg: a NoiseConfig (its ``enabled`` flag is the caller's business). rgb: (H, W, 3) uint8, the frame's
    colour (dark and specular surfaces); inst: (H, W) instance ids, 0 or 255 background (thin parts);
    without them those two artifacts are left out.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth must be (H, W) float metres, got {depth.shape} {depth.dtype}")
    if fx <= 0:
        raise ValueError(f"fx must be > 0, got {fx}")
    h, w = depth.shape
    z = depth.astype(np.float32)

    # 0. no reading whatever the pattern: the projector's shadow, dark and specular surfaces, thin parts
    z = np.where(unreadable(z, fx, cfg, rng, rgb, inst), 0.0, z).astype(np.float32)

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
