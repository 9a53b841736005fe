"""A real camera's looks for the training samples of rendered frames: the depth sensor on a frame, the colour
effects on a crop (``train.sensor``).

Depth. ``sensor_frame`` runs datagen's sensor model (datagen/noise.py: the projector's shadow, dark, specular
and thin parts without a reading, frayed edges, disparity noise and steps) on a frame's exact depth, with its
colour and instance mask. Its generator is keyed by the run's seed and the frame's name, so the noisy frame
is a pure function of the two, whichever process makes it: the instance cache keeps it beside the clean
one, and without the cache a sample makes the same one again. The labels and the NOCS map stay exact, as
they are under a real sensor: a frayed edge pixel keeps its object's coordinate and takes the depth behind.

Colour. ``camera_colour`` on a resized crop (S, S, 3) uint8, in this order: exposure (gain 2^U(-0.7, 0.5))
and gamma U(0.8, 1.25); white balance (a gain U(0.85, 1.15) a channel); on half the crops a Gaussian blur
of sigma U(0.3, 0.9) px of the crop; sensor noise, Gaussian with sigma = a + b sqrt(I) (read and shot
noise, a U(0, 0.02), b U(0, 0.03), I in [0, 1]); JPEG at quality U(30, 95).

Frames of ``real`` sources are a sensor's already: ``takes_sensor`` leaves them out.
"""

from __future__ import annotations

import hashlib

import cv2
import numpy as np

from datagen.noise import apply_depth_noise
from pipelines.data.frames import Frame, FrameSource

_STREAM = 0x5E4504  # the sensor's stream of a frame (apart from any other use of the run's seed)


def takes_sensor(source: FrameSource) -> bool:
    """Whether a source's frames are rendered (exact depth) and so take the sensor's looks in training."""
    return not source.name.startswith("real:")


def frame_generator(seed: int, name: str) -> np.random.Generator:
    """The sensor's generator of the frame named ``name`` (its prefix in its source) in a run of ``seed``."""
    digest = int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([int(seed), _STREAM, digest]))


def sensor_depth(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, fx: float, noise, seed: int,
                 name: str) -> np.ndarray:
    """A frame's depth (H, W) float metres through the sensor model ``noise`` (a datagen NoiseConfig), given its
    colour (H, W, 3) uint8 and mask (H, W) of instance ids (255 background)."""
    inst = np.where(mask == 255, 0, mask)  # (H, W) ids, 0 background
    return apply_depth_noise(depth, fx, noise, frame_generator(seed, name), rgb=rgb, inst=inst)


def sensor_frame(frame: Frame, fx: float, noise, seed: int, name: str) -> Frame:
    """``frame`` with its depth (uint16 mm) through the sensor model ``noise`` (a datagen NoiseConfig)."""
    noisy = sensor_depth(frame.rgb, frame.depth.astype(np.float32) / 1000.0, frame.mask, fx, noise, seed, name)
    depth_mm = np.clip(np.round(noisy * 1000.0), 0, 65535).astype(np.uint16)
    return Frame(frame.rgb, depth_mm, frame.mask, frame.coord, frame.label, frame.coord_bgr)


def camera_colour(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A real camera's colour effects on a crop (S, S, 3) uint8 (see the module docstring); the same shape back."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (S, S, 3) uint8, got {rgb.shape} {rgb.dtype}")
    img = rgb.astype(np.float32) / 255.0
    img = np.clip(img * 2.0 ** rng.uniform(-0.7, 0.5), 0.0, 1.0) ** rng.uniform(0.8, 1.25)
    img = img * rng.uniform(0.85, 1.15, 3).astype(np.float32)
    if rng.random() < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(0.3, 0.9)))
    a, b = rng.uniform(0.0, 0.02), rng.uniform(0.0, 0.03)
    sigma = a + b * np.sqrt(np.clip(img, 0.0, 1.0))
    img = img + sigma * rng.standard_normal(img.shape).astype(np.float32)
    out = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(out[:, :, ::-1]),  # OpenCV's channel order
                           [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 96))])
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1]) if ok else out
