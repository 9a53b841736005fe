"""Backbone names -> constructors, the two variants, and ``build_model``.

RGB backbones (``ModelConfig.rgb``): ``pixelformer`` (6D-ViT), ``psp`` (SPD's PSPNet), ``pvt``
(PVT v1 with Table I's settings); each maps (B, 3, S, S) -> (B, 32, S, S), S divisible by 32.
Point backbones (``ModelConfig.point``): ``pointformer`` (6D-ViT), ``mlp`` (SPD's), ``pt``
(Point Transformer); each maps (B, N, 3) -> (B, N, 64). Any pair makes a ``DeformNet``.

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

from dataclasses import dataclass, replace

import torch
from torch import nn

from model.config import POINT_BACKBONES, RGB_BACKBONES, ModelConfig
from model.deformnet import HEADS_LITE, HEADS_PAPER, DeformNet, MultiSourceAggregation
from model.init import init_parameters
from model.pixelformer import PIXELFORMER_LITE, PIXELFORMER_PAPER, Pixelformer
from model.point_mlp import POINT_MLP_LITE, POINT_MLP_PAPER, PointMLP
from model.point_transformer import PT_LITE, PT_PAPER, PointTransformer
from model.pointformer import POINTFORMER_LITE, POINTFORMER_PAPER, Pointformer
from model.psp import PSP_LITE, PSP_PAPER, PSPNet
from model.pvt import PVT, PVT_LITE, PVT_PAPER


@dataclass(frozen=True)
class ParameterCounts:
    total: int
    rgb_backbone: int
    point_backbone: int
    point_stem: int
    heads: int


def build_rgb_backbone(name: str, variant: str = "paper", img_size: int = 256) -> nn.Module:
    """(B, 3, S, S) -> (B, 32, S, S). Parameters are left as their constructors made them."""
    lite = variant == "lite"
    if name == "pixelformer":
        return Pixelformer(PIXELFORMER_LITE if lite else PIXELFORMER_PAPER)
    if name == "psp":
        return PSPNet(PSP_LITE if lite else PSP_PAPER)
    if name == "pvt":
        return PVT(PVT_LITE if lite else PVT_PAPER, img_size=img_size)
    raise ValueError(f"unknown RGB backbone {name!r} (expected one of: {', '.join(RGB_BACKBONES)})")


def build_point_backbone(name: str, variant: str = "paper", k: int = 16) -> nn.Module:
    """(B, N, 3) -> (B, N, 64). Parameters are left as their constructors made them."""
    lite = variant == "lite"
    if name == "pointformer":
        return Pointformer(POINTFORMER_LITE if lite else POINTFORMER_PAPER)
    if name == "mlp":
        return PointMLP(POINT_MLP_LITE if lite else POINT_MLP_PAPER)
    if name == "pt":
        return PointTransformer(replace(PT_LITE if lite else PT_PAPER, k=k))
    raise ValueError(f"unknown point backbone {name!r} (expected one of: {', '.join(POINT_BACKBONES)})")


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
