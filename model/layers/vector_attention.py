"""Point Transformer's vector self-attention over k nearest neighbours (Zhao et al. 2021, Eq. 3).

Conventions: features (B, N, C) channels last, points (B, N, 3), neighbour indices (B, N, k)
(each point's k nearest points of the same set, itself included).

  y_i = sum_j softmax_j( gamma(k_j - q_i + delta_ij) ) * (v_j + delta_ij),  delta_ij = theta(p_j - p_i)

theta: Linear(3, 3), BN, ReLU, Linear(3, C). gamma: BN, ReLU, Linear(C, C/s), BN, ReLU,
Linear(C/s, C/s); each of the C/s attention weights is shared by s channel groups ("share
planes", s = 8), as in the authors' layer. Batch norms act on the channel axis of any
(..., C) tensor (``PointBatchNorm``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.layers.point_ops import gather_points


class PointBatchNorm(nn.BatchNorm1d):
    """BatchNorm1d over the last axis of (..., C)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return super().forward(x.reshape(-1, shape[-1])).view(shape)


class PointTransformerLayer(nn.Module):
    """x (B, N, C), pos (B, N, 3), nbr (B, N, k) -> (B, N, C)."""

    def __init__(self, dim: int, share: int = 8) -> None:
        super().__init__()
        if dim % share:
            raise ValueError(f"PointTransformerLayer: dim {dim} is not divisible by share {share}")
        self.share = share
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(dim, dim)
        self.v = nn.Linear(dim, dim)
        self.pos_enc = nn.Sequential(nn.Linear(3, 3), PointBatchNorm(3), nn.ReLU(inplace=True),
                                     nn.Linear(3, dim))
        g = dim // share
        self.weight_enc = nn.Sequential(PointBatchNorm(dim), nn.ReLU(inplace=True), nn.Linear(dim, g),
                                        PointBatchNorm(g), nn.ReLU(inplace=True), nn.Linear(g, g))

    def forward(self, x: torch.Tensor, pos: torch.Tensor, nbr: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        k = nbr.shape[-1]
        q = self.q(x)  # (B, N, C)
        keys = gather_points(self.k(x), nbr)  # (B, N, k, C)
        values = gather_points(self.v(x), nbr)
        delta = self.pos_enc(gather_points(pos, nbr) - pos[:, :, None, :])  # (B, N, k, C)
        w = F.softmax(self.weight_enc(keys - q[:, :, None, :] + delta), dim=2)  # (B, N, k, C/s)
        out = (values + delta).view(b, n, k, self.share, c // self.share) * w[:, :, :, None, :]
        return out.sum(2).reshape(b, n, c)
