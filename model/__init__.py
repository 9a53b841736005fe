"""6D-ViT and its ablation baselines (SPD's PSPNet and MLP, PVT, Point Transformer) in plain PyTorch.

Imports only torch, numpy and the standard library (never ``datagen`` or ``pipelines``).

Entry points:
- ``ModelConfig``, ``LossWeights`` (``model.config``: plain data, importing it never imports torch)
- ``build_model(cfg, seed)`` / ``count_parameters(net)`` (``model.registry``)
- ``NetOutput(assign (B, N, Nc), deform (B, Nc, 3))``, ``nocs_estimate``, ``reconstructed_model``
  (``model.outputs``)
- ``LossTerms``, ``total_loss`` and the four losses (``model.losses``)

The names are loaded on first use, so that ``import model.config`` stays free of torch.
"""

from __future__ import annotations

import importlib

from model.backbones import POINT_BACKBONES, RGB_BACKBONES
from model.config import VARIANTS, LossWeights, ModelConfig

_LAZY = {
    "LossTerms": "model.losses", "chamfer_distance": "model.losses", "correspondence_loss": "model.losses",
    "deformation_loss": "model.losses", "entropy_loss": "model.losses", "total_loss": "model.losses",
    "NetOutput": "model.outputs", "autocast_forward": "model.outputs", "nocs_estimate": "model.outputs",
    "reconstructed_model": "model.outputs",
    "ParameterCounts": "model.registry", "build_model": "model.registry", "count_parameters": "model.registry",
}

__all__ = ["POINT_BACKBONES", "RGB_BACKBONES", "VARIANTS", "LossWeights", "ModelConfig", *sorted(_LAZY)]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'model' has no attribute {name!r}")
