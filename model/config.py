"""What to build and how to weigh its losses: the model's configuration, plain data (no torch).

Kept apart from the modules that build the networks so that reading a config, or evaluating results,
never imports torch.
"""

from __future__ import annotations

from dataclasses import dataclass

from model.backbones import POINT_BACKBONES, RGB_BACKBONES

VARIANTS: tuple[str, ...] = ("paper", "lite")
DEFAULT_IMG_SIZE: dict[str, int] = {"paper": 256, "lite": 128}


@dataclass(frozen=True)
class ModelConfig:
    """What network to build. ``img_size = 0`` means the variant's default (paper 256, lite 128);
    after construction it always holds the resolved crop size. ``n_pts`` is the number of observed
    points the data pipeline samples (the network accepts any N); ``nv_prior`` is the number of
    prior points, which sizes the assignment head; ``pt_k`` is Point Transformer's neighbourhood.
    ``center_points`` subtracts each instance's point centroid before the point backbone (SPD and
    6D-ViT feed camera-frame points as they are; the NOCS target does not depend on the
    translation, so centring only removes what the network would have to learn to ignore)."""

    rgb: str = "pixelformer"
    point: str = "pointformer"
    variant: str = "paper"
    img_size: int = 0
    n_pts: int = 1024
    nv_prior: int = 1024
    n_cat: int = 6
    pt_k: int = 16
    center_points: bool = False

    def __post_init__(self) -> None:
        for key, value, known in (("rgb", self.rgb, RGB_BACKBONES), ("point", self.point, POINT_BACKBONES),
                                  ("variant", self.variant, VARIANTS)):
            if value not in known:
                raise ValueError(f"ModelConfig.{key} must be one of {', '.join(known)}, got {value!r}")
        if self.img_size == 0:
            object.__setattr__(self, "img_size", DEFAULT_IMG_SIZE[self.variant])
        if self.img_size < 32 or self.img_size % 32:
            raise ValueError(f"ModelConfig.img_size must be a positive multiple of 32, got {self.img_size}")
        for key in ("n_pts", "nv_prior", "n_cat", "pt_k"):
            if getattr(self, key) < 1:
                raise ValueError(f"ModelConfig.{key} must be at least 1, got {getattr(self, key)}")


@dataclass(frozen=True)
class LossWeights:
    cd: float = 5.0
    cor: float = 1.0
    deform: float = 1.0
    spar: float = 1e-4
    ce: float = 0.0

    def __post_init__(self) -> None:
        for name in ("cd", "cor", "deform", "spar", "ce"):
            if getattr(self, name) < 0:
                raise ValueError(f"LossWeights.{name} must be non-negative, got {getattr(self, name)}")

    @classmethod
    def spd(cls) -> LossWeights:
        """SPD's code: deformation weight 0.01 instead of the paper's 1.0."""
        return cls(deform=0.01)
