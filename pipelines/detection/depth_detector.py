"""The depth detector (``detector.kind: depth``): depth segments (segments.py) classified from their
RGB-D crops (classifier.py).

Training samples, from every training frame: each segment, labelled with the category of the
ground-truth instance it overlaps with mask IoU >= 0.5 and background (0) otherwise (distractors,
clutter, merged or broken segments), and each ground-truth instance's own mask (>= 64 pixels) with
its category, so that the classifier also sees whole objects where a segment is imperfect. With
``sensor`` > 0 that share of the rendered frames (a draw keyed by the seed and the frame's name) gives
the same again from its depth through the run's sensor model (``pipelines.data.sensor``): the broken
and frayed segments a real camera's depth gives. The samples are built once, before the first step
(``collect``); RANSAC draws from ``np.random.default_rng((seed, frame index))``.

Training runs ``epochs * iters_per_epoch`` steps of ``batch_size`` samples (``iters_per_epoch`` 0:
one pass over the samples per epoch), AdamW, the config's schedule (``schedule: cosine``: warm-up
over ``warmup_fraction`` of the steps, then a cosine decay to 0 at the last one). Augmentation: a
left-right flip and a brightness / contrast change of the colour channels, and for a quarter of the
samples the look of a composite over a photograph: the geometry of a frame without a support plane
(``classifier.without_plane``), no depth reading outside the mask and another sample's colour there
(``as_composite``), so that the classifier also knows the categories where no plane is found and
the context is not the room's; drawn from a generator seeded by (seed, epoch). It runs in fp32,
and its length is a count of steps, so the classifier is the same on any machine; ``time_budget_min``
still ends it at the step that reaches it.

Detections: every proposal of a frame (segment or union) gives one detection per category whose
probability is at least 0.05 (its mask, its box, that probability as the score), as Mask R-CNN gives
one per class above its threshold; of two of the same category whose masks lie mostly in each other
(a union and its part) the more probable is kept (``suppress_contained``); then the
``max_detections`` most probable.

Checkpoint: ``<run>/checkpoints/detector_last.pt`` (kind ``detector``, ``detector_kind`` ``depth``:
classifier and optimiser state, epoch, step, history, the resolved config), written atomically
after every epoch; a resumed run continues after its last epoch, its samples built again.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from common.configtools import to_dict
from common.errors import UserError
from common.fileio import atomic_write, ensure_dir
from datagen.nocs_io import read_color, read_depth, read_mask
from pipelines.checkpoints import TrainResult, history_minutes
from pipelines.config import DetectorConfig, PipelineConfig
from pipelines.data.frames import FrameSource
from pipelines.data.sensor import frame_generator, sensor_depth, takes_sensor
from pipelines.detection.checkpoint import read_detector_checkpoint
from pipelines.detection.classifier import CropClassifier, segment_inputs, without_plane
from pipelines.detection.data import check_frames, frame_instances, masks_to_boxes
from pipelines.detection.infer import FrameDetections
from pipelines.detection.schedule import detector_lr
from pipelines.detection.segments import Segments, depth_segments
from pipelines.run_log import append_log, truncate_log

LOG_FIELDS = ("epoch", "loss", "accuracy", "lr", "steps", "seconds", "samples_per_s", "samples")
MATCH_IOU = 0.5
MIN_GT_PIXELS = 64
MIN_SCORE = 0.05
UNION_MARGIN = 0.1  # a union ranks before its detected part when it scores the part's class within this of it
NO_PLANE_P = 0.25  # training samples shown as composites: no support plane, no depth and another colour around them


@dataclass
class Samples:
    """The classifier's training set."""

    images: np.ndarray  # (N, 5, S, S) float16
    geometry: np.ndarray  # (N, G) float32
    labels: np.ndarray  # (N,) int64, 0 = background
    skipped: int = 0  # frames that failed to load


def read_rgbd(prefix: str) -> tuple[np.ndarray, np.ndarray]:
    """The colour (H, W, 3) uint8 and depth (H, W) float32 metres of a frame."""
    return read_color(prefix + "_color.png"), read_depth(prefix + "_depth.png").astype(np.float32) / 1000.0


def frame_segments(depth: np.ndarray, K, dc: DetectorConfig, index: int) -> Segments:
    return depth_segments(depth, K, dc.segments, np.random.default_rng((dc.seed, index)))


def label_segments(seg_masks: np.ndarray, gt_masks: np.ndarray, gt_classes: np.ndarray) -> np.ndarray:
    """(N,) the class of the ground-truth instance each segment overlaps with IoU >= 0.5, else 0."""
    labels = np.zeros(len(seg_masks), np.int64)
    if len(seg_masks) == 0 or len(gt_masks) == 0:
        return labels
    s = seg_masks.reshape(len(seg_masks), -1).astype(np.float32)
    g = gt_masks.reshape(len(gt_masks), -1).astype(np.float32)
    inter = s @ g.T  # (N, K)
    union = s.sum(1)[:, None] + g.sum(1)[None, :] - inter
    iou = inter / np.maximum(union, 1.0)
    best = iou.argmax(1)
    hit = iou[np.arange(len(s)), best] >= MATCH_IOU
    labels[hit] = gt_classes[best[hit]]
    return labels


def _depth_samples(rgb: np.ndarray, depth: np.ndarray, inst, K, dc: DetectorConfig, index: int):
    """The samples of one frame's depth: its segments, labelled, and its instances' own masks."""
    seg = frame_segments(depth, K, dc, index)
    gt = inst.masks.reshape(len(inst.masks), -1).sum(1) >= MIN_GT_PIXELS if len(inst.masks) else np.zeros(0, bool)
    masks = np.concatenate([seg.masks, inst.masks[gt]])
    labels = np.concatenate([label_segments(seg.masks, inst.masks, inst.class_ids), inst.class_ids[gt]])
    x = segment_inputs(rgb, depth, K, masks, seg.plane, dc.crop)
    return x.images.astype(np.float16), x.geometry, labels


def _frame_samples(args) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    prefix, K, dc, index, n_classes, noise, name = args
    try:
        rgb, depth = read_rgbd(prefix)
        inst = frame_instances(prefix, n_classes)
    except (UserError, OSError, ValueError):
        return None
    out = _depth_samples(rgb, depth, inst, K, dc, index)
    if noise is not None and frame_generator(dc.seed, "detector " + name).random() < dc.sensor:
        noisy = sensor_depth(rgb, depth, read_mask(prefix + "_mask.png"), K[0], noise, dc.seed, name)
        more = _depth_samples(rgb, noisy, inst, K, dc, index)
        out = tuple(np.concatenate([a, b]) for a, b in zip(out, more))
    return out


def collect(sources: list[FrameSource], dc: DetectorConfig, workers: int = 0, progress: bool = True,
            noise=None) -> Samples:
    """The training samples of every frame of ``sources`` (see the module doc); with ``noise`` (a datagen
    NoiseConfig) and ``dc.sensor`` > 0, that share of the rendered frames gives the samples of its sensor copy too."""
    jobs = [(str(s.root / p), s.K, dc, i, len(s.categories), noise if dc.sensor > 0 and takes_sensor(s) else None, p)
            for s in {id(s): s for s in sources}.values() for i, p in enumerate(s.prefixes)]
    if not jobs:
        raise UserError("the detector has no training frames")
    bar = tqdm(total=len(jobs), desc="detector samples", unit="frame", disable=not progress, leave=False)
    parts = []
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            for r in pool.map(_frame_samples, jobs, chunksize=8):
                parts.append(r)
                bar.update()
    else:
        for j in jobs:
            parts.append(_frame_samples(j))
            bar.update()
    bar.close()
    good = [p for p in parts if p is not None and len(p[2])]
    if not good:
        raise UserError("the detector's training frames gave no samples (no segment and no instance)")
    return Samples(np.concatenate([p[0] for p in good]), np.concatenate([p[1] for p in good]),
                   np.concatenate([p[2] for p in good]), sum(p is None for p in parts))


def total_steps(dc: DetectorConfig, n_samples: int) -> tuple[int, int]:
    """(steps per epoch, steps in all) of a training set of n_samples."""
    per_epoch = dc.iters_per_epoch or max(1, n_samples // dc.batch_size)
    return per_epoch, per_epoch * dc.epochs


def _augment(x: torch.Tensor, geo: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Left-right flips and colour changes of a batch (B, 5, S, S) with its geometry (B, G); and for
    ``NO_PLANE_P`` of the samples the look of a composite without depth behind the object
    (``as_composite``)."""
    B = len(x)
    flip = torch.rand(B, generator=gen) < 0.5
    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
    gain = 1 + 0.4 * (torch.rand(B, 1, 1, 1, generator=gen) - 0.5)  # contrast
    shift = 0.2 * (torch.rand(B, 1, 1, 1, generator=gen) - 0.5)  # brightness
    rgb = ((x[:, :3] * gain + shift).clamp(-0.5, 0.5))
    x = torch.cat([rgb, x[:, 3:]], 1)
    drop = torch.rand(B, generator=gen) < NO_PLANE_P
    other = torch.randperm(B, generator=gen)
    x = torch.where(drop[:, None, None, None], as_composite(x, x[other]), x)
    return x, torch.where(drop[:, None], without_plane(geo), geo)


def as_composite(x: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """Crops (B, 5, S, S) as a composite over a photograph gives them: no depth reading outside the mask,
    and the colour there that of ``background`` (B, 5, S, S), other crops."""
    inside = x[:, 3:4] > 0.5  # (B, 1, S, S)
    rgb = torch.where(inside, x[:, :3], background[:, :3])
    return torch.cat([rgb, x[:, 3:4], torch.where(inside, x[:, 4:5], torch.zeros_like(x[:, 4:5]))], 1)


def train_depth_detector(cfg: PipelineConfig, run_dir: str | Path, sources: list[FrameSource], last: Path,
                         log_path: Path, resume: bool = True, progress: bool = True):
    """Trains the crop classifier of ``cfg.detector`` (kind depth); returns pipelines.training.loop.TrainResult."""

    dc = cfg.detector
    ensure_dir(last.parent)
    torch.manual_seed(dc.seed)
    num_classes = len(cfg.categories) + 1
    net = CropClassifier(dc.classifier_width, num_classes)
    opt = torch.optim.AdamW(net.parameters(), lr=dc.lr, weight_decay=dc.weight_decay)
    start, step, history = 0, 0, []
    if resume and last.is_file():
        state = read_detector_checkpoint(last, expect=dc, categories=cfg.categories)[0]
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])  # the dropout masks go on as in one run
        start, step, history = state["epoch"] + 1, int(state["step"]), list(state["history"])
        truncate_log(log_path, start, LOG_FIELDS)
    elif log_path.is_file():
        log_path.unlink()
    if start >= dc.epochs:
        return TrainResult(last, start, False)
    spent_min = history_minutes(history)
    if dc.time_budget_min and spent_min >= dc.time_budget_min:
        return TrainResult(last, start, True)
    for s in {id(s): s for s in sources}.values():
        check_frames(s, "detector training")
        missing = [p for p in s.prefixes if not Path(f"{s.root / p}_depth.png").is_file()]
        if missing:
            raise UserError(f"detector training: {len(missing)} frames of {s.name} lack a depth image, first "
                            f"{s.root / missing[0]}_depth.png (detector.kind depth needs _depth.png)")
    t0 = time.perf_counter()
    data = collect(sources, dc, workers=dc.workers, progress=progress, noise=cfg.data.noise)
    collect_s = time.perf_counter() - t0
    if progress:
        counts = np.bincount(data.labels, minlength=num_classes)
        print(f"detector: {len(data.labels)} samples from the training frames in {collect_s:.0f} s "
              f"(background {counts[0]}, categories {counts[1:].tolist()}; {data.skipped} frames failed to load)",
              flush=True)
    images, geo, labels = torch.from_numpy(data.images), torch.from_numpy(data.geometry), torch.from_numpy(data.labels)
    per_epoch, total = total_steps(dc, len(labels))
    t_run = time.perf_counter()
    for epoch in range(start, dc.epochs):
        gen = torch.Generator().manual_seed(dc.seed * 100_003 + epoch)
        net.train()
        loss_sum = correct = seen = steps = 0
        t_ep = time.perf_counter()
        cut = False
        order = torch.cat([torch.randperm(len(labels), generator=gen)
                           for _ in range(math.ceil(per_epoch * dc.batch_size / len(labels)))])
        bar = tqdm(range(per_epoch), desc=f"detector epoch {epoch + 1}/{dc.epochs}", unit="step",
                   disable=not progress, leave=False)
        for i in bar:
            if dc.time_budget_min and spent_min + (time.perf_counter() - t_run) / 60 >= dc.time_budget_min and steps:
                cut = True
                break
            idx = order[i * dc.batch_size : (i + 1) * dc.batch_size]
            x, shape = _augment(images[idx].float(), geo[idx], gen)
            y = labels[idx]
            lr = detector_lr(dc, step, epoch, total)
            for g in opt.param_groups:
                g["lr"] = lr
            logits = net(x, shape)
            loss = F.cross_entropy(logits, y)
            if not torch.isfinite(loss):
                raise UserError(f"detector: non-finite loss at epoch {epoch + 1}, step {steps + 1}; training "
                                f"stopped, the last good checkpoint is {last if last.is_file() else 'none'}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            steps += 1
            loss_sum += float(loss.detach()) * len(y)
            correct += int((logits.argmax(1) == y).sum())
            seen += len(y)
            bar.set_postfix(loss=f"{loss_sum / seen:.3f}")
        secs = time.perf_counter() - t_ep
        row = {"epoch": epoch, "loss": round(loss_sum / max(seen, 1), 5), "accuracy": round(correct / max(seen, 1), 4),
               "lr": round(detector_lr(dc, max(step - 1, 0), epoch, total), 8), "steps": steps,
               "seconds": round(secs, 2),
               "samples_per_s": round(seen / max(secs, 1e-9), 1), "samples": len(labels)}
        history.append(row)
        state = {"version": 1, "kind": "detector", "detector_kind": "depth", "epoch": epoch, "step": step,
                 "num_classes": num_classes, "categories": cfg.categories.describe(), "config": to_dict(cfg),
                 "model_config": to_dict(dc),
                 "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
                 "optimizer": opt.state_dict(), "torch_rng": torch.get_rng_state(), "history": history,
                 "collect_seconds": round(collect_s, 2), "frames_skipped": data.skipped}
        atomic_write(last, lambda p, state=state: torch.save(state, p))
        append_log(log_path, row, LOG_FIELDS)
        if progress:
            print(f"detector epoch {epoch + 1}/{dc.epochs}: loss {row['loss']:.4f}, accuracy {row['accuracy']:.3f} "
                  f"({steps} steps, {secs:.0f} s)", flush=True)
        if cut:
            if progress:
                print(f"detector: time budget of {dc.time_budget_min} min reached in epoch {epoch + 1}; stopping",
                      flush=True)
            return TrainResult(last, epoch + 1, True)
    return TrainResult(last, len(history), False)


class DepthDetector:
    """Depth segments classified by a trained CropClassifier; ``detect`` takes RGB-D frames."""

    needs_depth = True

    def __init__(self, net: CropClassifier, dc: DetectorConfig):
        self.net, self.dc = net.eval(), dc
        self.device = torch.device("cpu")

    def to(self, device: torch.device | str) -> DepthDetector:
        self.device = torch.device(device)
        self.net = self.net.to(self.device)
        return self

    @property
    def name(self) -> str:
        return f"depth segments + RGB-D crop classifier ({self.dc.crop} px, width {self.dc.classifier_width})"

    def detect(self, rgbs: list[np.ndarray], depths: list[np.ndarray], K, prefixes: list[str]) -> list[FrameDetections]:
        """The detections of a batch of frames with intrinsics K = (fx, fy, cx, cy)."""
        return [self.detect_one(r, d, K, p) for r, d, p in zip(rgbs, depths, prefixes)]

    @torch.inference_mode()
    def detect_one(self, rgb: np.ndarray, depth: np.ndarray, K, prefix: str, index: int = 0) -> FrameDetections:
        """The detections of one frame: rgb (H, W, 3) uint8, depth (H, W) float metres."""
        H, W = depth.shape
        seg = frame_segments(depth, K, self.dc, index)
        empty = FrameDetections(prefix, np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.float32),
                                np.zeros((0, H, W), bool))
        if not len(seg.masks):
            return empty
        x = segment_inputs(rgb, depth, K, seg.masks, seg.plane, self.dc.crop)
        logits = self.net(torch.from_numpy(x.images).to(self.device), torch.from_numpy(x.geometry).to(self.device))
        probs = logits.float().softmax(1)[:, 1:].cpu().numpy()  # (N, K)
        rank = union_ranks(probs, seg.n_single, seg.pairs, self.dc.min_score)
        seg_i, cls = np.nonzero(probs >= MIN_SCORE)
        scores = probs[seg_i, cls]
        order = np.argsort(-rank[seg_i, cls], kind="stable")
        seg_i, cls, scores = seg_i[order], cls[order], scores[order]
        keep = suppress_contained(seg.masks, seg_i, cls)[: self.dc.max_detections]
        seg_i, cls, scores = seg_i[keep], cls[keep], scores[keep]
        if not len(seg_i):
            return empty
        masks = seg.masks[seg_i]
        return FrameDetections(prefix, masks_to_boxes(masks).astype(np.float64), (cls + 1).astype(np.int64),
                               scores.astype(np.float32), masks)


def union_ranks(probs: np.ndarray, n_single: int, pairs: np.ndarray | None, min_score: float,
                margin: float = UNION_MARGIN) -> np.ndarray:
    """The order of the proposals' class scores ``probs`` (N, K), segments then unions: (N, K), their scores
    except that a union of a part and a fragment that is no object (none of its scores reaches ``min_score``) ranks
    just before the part, in the union's class, where it scores that class at least ``min_score`` and within
    ``margin`` of the part. An object that depth edges cut into two segments (a mug's handle, a laptop's lid) is
    then detected whole rather than as its larger part; ``suppress_contained`` drops the part."""
    rank = probs.astype(np.float64)
    if pairs is None or not len(pairs):
        return rank
    if probs.ndim != 2 or pairs.shape != (len(probs) - n_single, 2):
        raise ValueError(f"union ranks: expected probs (N, K) and pairs (N - {n_single}, 2), got {probs.shape} "
                         f"and {pairs.shape}")
    objects = probs[:n_single].max(1) >= min_score  # (n_single,) segments that are an object themselves
    for u, pair in enumerate(pairs):
        row = n_single + u
        c = int(probs[row].argmax())
        for part, other in (pair, pair[::-1]):
            if not objects[other] and probs[row, c] >= min_score and probs[row, c] >= probs[part, c] - margin:
                rank[row, c] = max(rank[row, c], probs[part, c] + 1e-3)
    return rank


def suppress_contained(masks: np.ndarray, seg_i: np.ndarray, cls: np.ndarray, overlap: float = 0.5) -> np.ndarray:
    """Indices of the detections kept, in order: a detection (proposal ``seg_i``, class ``cls``, sorted by score)
    is dropped when more than ``overlap`` of the smaller of its mask and a kept one's of the same class lies in
    both (a part of a union, or a union around a better detection)."""
    flat = masks.reshape(len(masks), -1).astype(np.float32)
    inter = flat @ flat.T  # (P, P) pixels in common
    area = np.diag(inter)
    kept: list[int] = []
    for d, (i, c) in enumerate(zip(seg_i, cls)):
        if all(cls[k] != c or inter[i, seg_i[k]] <= overlap * min(area[i], area[seg_i[k]]) for k in kept):
            kept.append(d)
    return np.asarray(kept, np.int64)


def build_depth_detector(state: dict, dc: DetectorConfig, path) -> DepthDetector:
    net = CropClassifier(dc.classifier_width, int(state["num_classes"]))
    try:
        net.load_state_dict(state["model"])
    except RuntimeError as e:
        raise UserError(f"detector checkpoint {path} does not fit its own config ({str(e).splitlines()[0]})") from None
    return DepthDetector(net, dc)
