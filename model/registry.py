"""``build_model``: a ``DeformNet`` of the backbones a config names, the two variants, the parameter counts.

RGB backbones (``ModelConfig.rgb``): ``pixelformer`` (6D-ViT), ``psp`` (SPD's PSPNet), ``pvt``
(PVT v1 with Table I's settings); each maps (B, 3, S, S) -> (B, 32, S, S), S divisible by 32.
Point backbones (``ModelConfig.point``): ``pointformer`` (6D-ViT), ``mlp`` (SPD's), ``pt``
(Point Transformer); each maps (B, N, 3) -> (B, N, 64). Any pair makes a ``DeformNet``. The names and
their builders are one mapping a branch, ``model.backbones``.

Variants: ``paper`` (the published sizes, crop 256) and ``lite`` (a CPU-trainable member of the
same family, crop 128): every backbone and the heads have a lite spec, documented where it is
defined (``PIXELFORMER_LITE``, ``POINTFORMER_LITE``, ``PSP_LITE``, ``PVT_LITE``, ``PT_LITE``,
``POINT_MLP_LITE``, ``HEADS_LITE``). In short: depthwise 3x3 in Pixelformer's C-FFN, decoder
width 128, Pointformer at half width and expansion with one block a stage, ResNet-18 at half
width, heads at half width; same stages, heads, ratios and topology. Their step times: BENCHMARKS.md
("Speed").

Parameter counts (``count_parameters``), chosen to match the authors' bookkeeping:
- ``rgb_backbone``: every parameter of ``net.rgb_backbone`` (Pixelformer: 36,264,962; PSPNet:
  13,975,139).
- ``point_backbone``: every parameter of ``net.point_backbone`` except its ``stem``. Pointformer's
  stem is the shared MLP 3 -> 64 -> 64 "before the main network", which the authors count with
  the instance geometry, outside the branch (Pointformer: 6,083,904). SPD's MLP has no stem: it
  is the whole point branch (8,576).
- ``point_stem``: that stem (4,416 for Pointformer, 0 otherwise); ``heads``: the aggregation heads.
- ``total`` = all of them (6D-ViT: 46,695,764; SPD: 18,326,197).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.backbones import POINT_BACKBONES, RGB_BACKBONES
from model.config import ModelConfig
from model.deformnet import HEADS_LITE, HEADS_PAPER, DeformNet, MultiSourceAggregation
from model.init import init_parameters


@dataclass(frozen=True)
class ParameterCounts:
    total: int
    rgb_backbone: int
    point_backbone: int
    point_stem: int
    heads: int


def build_rgb_backbone(name: str, variant: str = "paper", img_size: int = 256) -> nn.Module:
    """(B, 3, S, S) -> (B, 32, S, S), by ``model.backbones.RGB_BACKBONES``. Parameters are left as their
    constructors made them."""
    if name not in RGB_BACKBONES:
        raise ValueError(f"unknown RGB backbone {name!r} (expected one of: {', '.join(RGB_BACKBONES)})")
    return RGB_BACKBONES[name](variant, img_size)


def build_point_backbone(name: str, variant: str = "paper", k: int = 16) -> nn.Module:
    """(B, N, 3) -> (B, N, 64), by ``model.backbones.POINT_BACKBONES``. Parameters are left as their
    constructors made them."""
    if name not in POINT_BACKBONES:
        raise ValueError(f"unknown point backbone {name!r} (expected one of: {', '.join(POINT_BACKBONES)})")
    return POINT_BACKBONES[name](variant, k)


def build_model(cfg: ModelConfig, seed: int = 0) -> DeformNet:
    """The network ``cfg`` names, in training mode, parameters drawn from a generator seeded with ``seed``.

    Same (cfg, seed) -> identical parameters. Built on the meta device first, so no time is spent
    on (and no global random state is consumed by) PyTorch's own initialisation.
    """
    if not isinstance(cfg, ModelConfig):
        raise ValueError(f"build_model: expected a ModelConfig, got {type(cfg).__name__}")
    with torch.device("meta"):
        net = DeformNet(build_rgb_backbone(cfg.rgb, cfg.variant, cfg.img_size),
                        build_point_backbone(cfg.point, cfg.variant, cfg.pt_k),
                        MultiSourceAggregation(HEADS_LITE if cfg.variant == "lite" else HEADS_PAPER,
                                               n_cat=cfg.n_cat, nv_prior=cfg.nv_prior),
                        center_points=cfg.center_points)
    net.to_empty(device="cpu")
    init_parameters(net, torch.Generator().manual_seed(seed))
    return net.train()


def _numel(module: nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def count_parameters(net: DeformNet) -> ParameterCounts:
    """Parameter counts with the authors' bookkeeping (see the module docstring)."""
    stem = getattr(net.point_backbone, "stem", None)
    return ParameterCounts(total=_numel(net), rgb_backbone=_numel(net.rgb_backbone),
                           point_backbone=_numel(net.point_backbone) - _numel(stem), point_stem=_numel(stem),
                           heads=_numel(net.heads))
