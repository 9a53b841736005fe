"""`pipeline model-summary`: parameter counts and CPU forward latency of one network, as one JSON object.

Counts follow ``model.registry.count_parameters`` (the authors' bookkeeping: Pointformer's
3 -> 64 -> 64 stem is counted with the heads, not with the point backbone). The latency is the
median wall time of ``repeats`` forward passes at batch 1 (after one warm-up pass) in
``torch.inference_mode`` with the network in eval mode, on random inputs of the configured crop
size, ``n_pts`` points and ``nv_prior`` prior points, with torch's current thread count.
"""

from __future__ import annotations

import json
import statistics
import time

import torch

from common.errors import UserError
from model.backbones import POINT_BACKBONES, RGB_BACKBONES
from model.config import VARIANTS, ModelConfig
from model.registry import build_model, count_parameters


def _random_inputs(cfg: ModelConfig, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
    s, n, nv = cfg.img_size, cfg.n_pts, cfg.nv_prior
    rgb = torch.randn(batch, 3, s, s, generator=generator)
    points = torch.randn(batch, n, 3, generator=generator) * 0.1
    choose = torch.randint(0, s * s, (batch, n), generator=generator)
    category = torch.randint(0, cfg.n_cat, (batch,), generator=generator)
    prior = torch.rand(batch, nv, 3, generator=generator) - 0.5
    return rgb, points, choose, category, prior


def summarize(cfg: ModelConfig, repeats: int = 5) -> dict:
    """The summary of ``cfg`` as a dict (what ``print_model_summary`` prints)."""
    net = build_model(cfg).eval()
    counts = count_parameters(net)
    inputs = _random_inputs(cfg, 1, torch.Generator().manual_seed(0))
    times = []
    with torch.inference_mode():
        net(*inputs)  # warm-up: allocator and oneDNN primitive caches
        for _ in range(repeats):
            t0 = time.perf_counter()
            net(*inputs)
            times.append(time.perf_counter() - t0)
    return {
        "rgb": cfg.rgb, "point": cfg.point, "variant": cfg.variant,
        "img_size": cfg.img_size, "n_pts": cfg.n_pts, "nv_prior": cfg.nv_prior,
        "total": counts.total, "rgb_backbone": counts.rgb_backbone, "point_backbone": counts.point_backbone,
        "point_stem": counts.point_stem, "heads": counts.heads,
        "latency_ms_per_instance": round(1000 * statistics.median(times), 2),
        "repeats": repeats, "threads": torch.get_num_threads(),
    }


def print_model_summary(rgb: str, point: str, variant: str, img_size: int | None, repeats: int) -> None:
    """Prints one JSON object: counts (total, rgb_backbone, point_backbone, ...) and the latency."""
    if rgb not in RGB_BACKBONES:
        raise UserError(f"unknown RGB backbone '{rgb}' (expected one of: {', '.join(RGB_BACKBONES)})")
    if point not in POINT_BACKBONES:
        raise UserError(f"unknown point backbone '{point}' (expected one of: {', '.join(POINT_BACKBONES)})")
    if variant not in VARIANTS:
        raise UserError(f"unknown variant '{variant}' (expected one of: {', '.join(VARIANTS)})")
    if img_size is not None and (img_size < 32 or img_size % 32):
        raise UserError(f"--img-size must be a positive multiple of 32, got {img_size}")
    if repeats < 1:
        raise UserError(f"--repeats must be at least 1, got {repeats}")
    try:
        cfg = ModelConfig(rgb=rgb, point=point, variant=variant, img_size=img_size or 0)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(summarize(cfg, repeats)))
