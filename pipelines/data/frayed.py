"""A mask's frayed edge: the pixels on its boundary whose depth a sensor took from behind (or in front of) the
object (``eval.reject_frayed``).

A real sensor's correlation window blurs depth edges over a few pixels, so a mask that is exact in the image
(the ground truth's) or generous (a detector's) holds boundary pixels whose depth lies on the table or the wall
behind: back-projected, they are points metres from the object, and Umeyama's fit and the refinement take
them as the object's. The rule, on a crop: the band is the mask's valid pixels (depth > 0) within ``BAND`` px
of its edge (outside an erosion by a 3 x 3 square, ``BAND`` times); a band pixel is frayed when its depth
differs from the median depth of the mask's valid pixels within ``RADIUS`` px of it by more than
max(``ABS_M``, ``REL`` x its depth). The median stands while the frayed pixels are fewer than the object's
near the pixel, as they are where an edge frays by a pixel or two.
"""

from __future__ import annotations

import cv2
import numpy as np

BAND = 3  # px from the mask's edge
RADIUS = 3  # px: the pixels that judge a band pixel lie within a (2 RADIUS + 1)^2 window
ABS_M = 0.02  # metres
REL = 0.03  # of the pixel's depth


def frayed_edge(depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the frayed pixels of ``mask`` (H, W) bool given ``depth`` (H, W) (uint16 mm or float m; 0 =
    no reading, never part of the mask's valid pixels)."""
    if depth.shape != mask.shape or depth.ndim != 2:
        raise ValueError(f"depth and mask must be the same (H, W), got {depth.shape} and {mask.shape}")
    z = depth.astype(np.float32) / (1000.0 if depth.dtype == np.uint16 else 1.0)  # (H, W) metres
    valid = mask & (z > 0)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=BAND,
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    ys, xs = np.nonzero(valid & (inner == 0))  # (B,) the band
    out = np.zeros(mask.shape, dtype=bool)
    if len(ys) == 0:
        return out
    k = 2 * RADIUS + 1
    zp = np.pad(np.where(valid, z, np.nan), RADIUS, constant_values=np.nan)  # (H + 2R, W + 2R)
    dy, dx = np.divmod(np.arange(k * k), k)  # (k^2,) offsets into the padded map
    near = zp[ys[:, None] + dy[None, :], xs[:, None] + dx[None, :]]  # (B, k^2), the pixel itself among them
    ref = np.nanmedian(near, axis=1)  # (B,)
    zb = z[ys, xs]
    out[ys, xs] = np.abs(zb - ref) > np.maximum(ABS_M, REL * zb)
    return out
