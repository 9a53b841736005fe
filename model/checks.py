"""Input checks shared by the networks: each raises ValueError naming the expected shape."""

from __future__ import annotations

import torch


def check_crop(rgb: torch.Tensor, who: str) -> None:
    """rgb must be (B, 3, S, S) with S divisible by 32 (five halvings in the pyramid encoders)."""
    if rgb.dim() != 4 or rgb.shape[1] != 3 or rgb.shape[2] != rgb.shape[3] or rgb.shape[2] % 32:
        raise ValueError(f"{who}: expected a crop (B, 3, S, S), S divisible by 32, got {tuple(rgb.shape)}")


def check_points(points: torch.Tensor, who: str) -> None:
    """points must be (B, N, 3)."""
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"{who}: expected points (B, N, 3), got {tuple(points.shape)}")
