"""The torch datasets of SPD's samples: training (one random instance of each frame) and evaluation
(every ground-truth instance of each frame), and their collate.

Randomness: each sample draws from ``np.random.default_rng((seed, epoch, index))``, so a sample is
the same whatever the number of DataLoader workers and whichever worker builds it.
A frame that fails to load yields ``None``; ``collate`` drops those and counts them.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from common.errors import UserError
from pipelines.data.frames import FrameSource, frames_of, read_frame, spread_subset
from pipelines.data.instance_choice import instance_order, weights_or_none
from pipelines.data.samples import build_sample, decode_instance, instance_sample
from pipelines.data.sensor import sensor_frame, takes_sensor

# ---------------------------------------------------------------------------------------------
# torch datasets


class TrainDataset(torch.utils.data.Dataset):
    """Training samples from one or more sources: one random instance of each listed frame.

    category_weights: one positive weight per category for the choice of the instance within a frame
    (``instance_choice.instance_order``); None or equal weights: uniform, SPD's.

    cache: an ``instance_cache.InstanceCache`` of the same sources and img_size; samples are then
    drawn from it instead of the files, and are the same samples.

    hidden_mugs_symmetric: a mug whose handle is hidden gets the canonical rotation about y, as the
    symmetric classes do (its NOCS target is otherwise ambiguous up to that rotation).

    sensor: a ``config.SensorAugment`` (None: none), and noise the datagen NoiseConfig its depth draws use: a
    sample of a rendered frame takes the frame's sensor depth with probability ``sensor.depth`` (the cache's
    copy, or ``sensor.sensor_frame`` made here, the same), a real camera's colour with ``sensor.colour``.
    backdrop: the probability of a dead-leaves image around the object (``backdrop.swap_backdrop``).
    """

    def __init__(self, sources: list[FrameSource], priors: np.ndarray, img_size: int = 256, n_pts: int = 1024,
                 augment: bool = True, seed: int = 0, length: int | None = None, cache=None,
                 category_weights: tuple[float, ...] | None = None, hidden_mugs_symmetric: bool = False,
                 sensor=None, noise=None, backdrop: float = 0.0):
        if not sources:
            raise UserError("no training sources")
        cats = sources[0].categories
        for s in sources[1:]:
            cats.check_same(s.categories, f"training source {s.name} ({s.root})", f"{sources[0].name}")
        if priors.ndim != 3 or priors.shape[0] != len(cats) or priors.shape[2] != 3:
            raise ValueError(f"priors must be ({len(cats)}, Nc, 3), one per category, got {priors.shape}")
        self.n_classes = len(cats)
        self.category_weights = weights_or_none(category_weights, len(cats))  # None: uniform
        if img_size % 32:
            raise ValueError(f"img_size must be a multiple of 32, got {img_size}")
        self.items = [(s, p) for s in sources for p in s.prefixes]
        if not self.items:
            raise UserError("no training frames")
        self.priors, self.img_size, self.n_pts, self.augment = priors, img_size, n_pts, augment
        self.seed, self.epoch = seed, 0
        self.hidden_mugs_symmetric = hidden_mugs_symmetric
        self.p_depth = sensor.depth if sensor is not None else 0.0
        self.p_colour = sensor.colour if sensor is not None else 0.0
        if self.p_depth > 0 and noise is None:
            raise ValueError("sensor.depth > 0 needs the noise parameters (a NoiseConfig)")
        if self.p_depth > 0 and cache is not None and not cache.info.get("sensor"):
            raise ValueError("the instance cache holds no sensor depth (build it with the noise parameters)")
        self.noise = noise
        if not 0 <= backdrop <= 1:
            raise ValueError(f"backdrop must be a probability, got {backdrop}")
        self.backdrop = backdrop
        self.length = length or len(self.items)
        self.cache = cache
        if cache is not None:
            if cache.info["img_size"] != img_size:
                raise ValueError(f"the instance cache holds {cache.info['img_size']} px crops, not {img_size}")
            # item -> the cache's frame row (a weighted source's copies share their rows)
            row = {(s.name, str(s.root), p): k for k, (s, p) in enumerate(frames_of(sources))}
            if len(cache.frames) != len(row):
                raise ValueError(f"the instance cache has {len(cache.frames)} frames, the sources {len(row)}")
            self.rows = [row[(s.name, str(s.root), p)] for s, p in self.items]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.length

    def _sensor(self, source: FrameSource, rng: np.random.Generator) -> bool:
        """Whether this sample takes its frame's sensor depth (a draw only where it may)."""
        return self.p_depth > 0 and takes_sensor(source) and rng.random() < self.p_depth

    def __getitem__(self, index: int) -> dict | None:
        rng = np.random.default_rng((self.seed, self.epoch, index))
        item = index % len(self.items) if self.length == len(self.items) else int(rng.integers(len(self.items)))
        source, prefix = self.items[item]
        try:
            if self.cache is not None:
                got = self.cache.frame(self.rows[item])
                if got is None:
                    return None
                stored, n = got
                cats = {} if self.category_weights is None else \
                    {i: int(self.cache.arrays["category"][r]) for i, r in stored.items()}
                for idx in instance_order(rng, cats, n, self.category_weights):  # the first valid one, as below
                    if int(idx) in stored:
                        inst = self.cache.instance(stored[int(idx)], sensor=self._sensor(source, rng))
                        return instance_sample(inst, source, self.priors, self.n_pts, rng, self.augment,
                                               self.hidden_mugs_symmetric, self.p_colour, self.backdrop)
                return None
            frame = read_frame(str(source.root / prefix), self.n_classes)
            cats = {} if self.category_weights is None else \
                {i: int(c) - 1 for i, c in enumerate(np.asarray(frame.label["class_ids"]).reshape(-1))}
            for idx in instance_order(rng, cats, len(frame.label["instance_ids"]), self.category_weights):
                # the first instance with enough valid pixels
                inst = decode_instance(frame, int(idx), self.img_size, frame.coord_bgr)
                if inst is None:
                    continue
                if self._sensor(source, rng):  # its sensor copy, where that keeps enough pixels
                    noisy = sensor_frame(frame, source.K[0], self.noise, self.seed, prefix)
                    inst = decode_instance(noisy, int(idx), self.img_size, frame.coord_bgr) or inst
                return instance_sample(inst, source, self.priors, self.n_pts, rng, self.augment,
                                       self.hidden_mugs_symmetric, self.p_colour, self.backdrop)
        except (UserError, OSError, ValueError, KeyError, pickle.UnpicklingError, EOFError):
            return None
        return None


@dataclass(frozen=True)
class EvalItem:
    frame: int  # index into the source's prefixes
    instance: int  # index into the frame's label


class EvalDataset(torch.utils.data.Dataset):
    """Deterministic samples of every ground-truth instance of every frame (ground-truth masks).

    With ``gt_samples`` False only the decoded frame and its label are returned (detection input);
    ``reject_frayed``: the masks' frayed edges left out (``pipelines.data.frayed``).
    """

    def __init__(self, source: FrameSource, priors: np.ndarray, img_size: int = 256, n_pts: int = 1024,
                 max_frames: int | None = None, gt_samples: bool = True, reject_frayed: bool = False):
        self.source, self.priors, self.img_size, self.n_pts = source, priors, img_size, n_pts
        self.reject_frayed = reject_frayed
        self.gt_samples = gt_samples
        self.frames = spread_subset(len(source.prefixes), max_frames)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, k: int) -> dict | None:
        """All samples of the k-th selected frame plus the frame's ground truth for the results file."""
        f = int(self.frames[k])
        prefix = str(self.source.root / self.source.prefixes[f])
        try:
            frame = read_frame(prefix, len(self.source.categories))
        except (UserError, OSError, ValueError, pickle.UnpicklingError, EOFError):
            return None
        lab = frame.label
        samples, kept = [], []
        for i in range(len(lab["instance_ids"]) if self.gt_samples else 0):
            smp = build_sample(frame, i, self.source, self.priors, self.img_size, self.n_pts, None, False,
                               reject_frayed=self.reject_frayed)
            if smp is not None:
                samples.append(smp)
                kept.append(i)
        return {"frame": f, "prefix": prefix, "data": frame, "label": lab, "kept": kept, "samples": samples}


def collate(batch: list[dict | None]) -> dict[str, Any]:
    """Stacks samples into tensors, dropping the None of frames that failed; counts them."""
    good = [b for b in batch if b is not None]
    out: dict[str, Any] = {"n_skipped": len(batch) - len(good)}
    if good:
        for key in good[0]:
            out[key] = torch.from_numpy(np.stack([b[key] for b in good]))
    return out


def worker_init(worker_id: int) -> None:
    """Keeps each DataLoader worker single-threaded (samples carry their own seeds)."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
