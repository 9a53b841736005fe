"""6D-ViT and its ablation baselines (SPD's PSPNet and MLP, PVT, Point Transformer) in plain PyTorch.

Imports only torch, numpy and the standard library (never ``datagen`` or ``pipelines``).

Entry points:
- ``ModelConfig`` / ``build_model(cfg, seed)`` / ``count_parameters(net)`` (``model.registry``)
- ``NetOutput(assign (B, N, Nc), deform (B, Nc, 3))``, ``nocs_estimate``, ``reconstructed_model``
  (``model.outputs``)
- ``LossWeights``, ``LossTerms``, ``total_loss`` and the four losses (``model.losses``)
"""

from model.losses import (
    LossTerms,
    LossWeights,
    chamfer_distance,
    correspondence_loss,
    deformation_loss,
    entropy_loss,
    total_loss,
)
from model.outputs import NetOutput, nocs_estimate, reconstructed_model
from model.registry import (
    POINT_BACKBONES,
    RGB_BACKBONES,
    VARIANTS,
    ModelConfig,
    ParameterCounts,
    build_model,
    count_parameters,
)

__all__ = [
    "POINT_BACKBONES", "RGB_BACKBONES", "VARIANTS", "LossTerms", "LossWeights", "ModelConfig", "NetOutput",
    "ParameterCounts", "build_model", "chamfer_distance", "correspondence_loss", "count_parameters",
    "deformation_loss", "entropy_loss", "nocs_estimate", "reconstructed_model", "total_loss",
]
