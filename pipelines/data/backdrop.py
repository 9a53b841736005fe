"""Another scene behind a training sample's object: a dead-leaves image around it (``train.backdrop``).

The demo's frames show every object in one kind of room, and the RGB branch learns that room as much as the
object: over a photograph the crop around the object is unlike anything it saw. With probability
``train.backdrop`` a sample's resized crop (S, S) keeps its object's pixels (the instance's valid pixels,
grown by one pixel) and shows around them a dead-leaves image: discs of random colours, their radii drawn
from a power law (density ~ r^-3) and painted one over another, the classic model of natural images'
occlusions and scale-free edges (Lee, Mumford and Huang 2001). No photograph enters training.
"""

from __future__ import annotations

import cv2
import numpy as np

LEAVES = 80  # discs a backdrop


def dead_leaves(size: int, rng: np.random.Generator, leaves: int = LEAVES) -> np.ndarray:
    """A dead-leaves image (size, size, 3) uint8: ``leaves`` discs with radii of density ~ r^-3 in
    [size / 40, size / 2], random colours, painted in order (each over the earlier ones)."""
    if size < 8:
        raise ValueError(f"size must be >= 8, got {size}")
    img = np.empty((size, size, 3), np.uint8)
    img[:] = rng.integers(0, 256, 3)
    lo, hi = max(1.0, size / 40), size / 2
    u = rng.random(leaves)
    radii = 1.0 / np.sqrt(u / hi ** 2 + (1 - u) / lo ** 2)  # inverse CDF of density ~ r^-3 on [lo, hi]
    centres = rng.uniform(-0.1 * size, 1.1 * size, (leaves, 2))
    colours = rng.integers(0, 256, (leaves, 3))
    for (x, y), r, c in zip(centres, radii, colours):
        cv2.circle(img, (int(x), int(y)), int(round(r)), tuple(int(v) for v in c), -1, lineType=cv2.LINE_AA)
    return img


def object_mask(pixels: np.ndarray, side: int, size: int) -> np.ndarray:
    """(size, size) bool: where a crop's valid pixels (indices into its side x side window) fall in the crop
    resized to size, grown by one pixel."""
    ratio = size / side
    rows = np.floor((pixels // side) * ratio).astype(np.int64)
    cols = np.floor((pixels % side) * ratio).astype(np.int64)
    m = np.zeros((size, size), np.uint8)
    m[np.clip(rows, 0, size - 1), np.clip(cols, 0, size - 1)] = 1
    return cv2.dilate(m, np.ones((3, 3), np.uint8)).astype(bool)


def swap_backdrop(rgb: np.ndarray, inside: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``rgb`` (S, S, 3) uint8 with a dead-leaves image where ``inside`` (S, S) is False."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or inside.shape != rgb.shape[:2]:
        raise ValueError(f"rgb must be (S, S, 3) and inside (S, S), got {rgb.shape} and {inside.shape}")
    return np.where(inside[..., None], rgb, dead_leaves(rgb.shape[0], rng))
