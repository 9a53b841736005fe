"""Point Transformer (Zhao et al. 2021), semantic-segmentation form: the "PT" point branch of the ablation.

Conventions: points (B, N, 3) in, per-point features (B, N, out_dim) out (out_dim 64); inside,
features are channels-last (B, M, C) with their points (B, M, 3). Plain PyTorch: neighbours by
chunked brute-force kNN, sampling by farthest-point sampling (``model.layers.point_ops``).

Encoder, level i: a transition down (level 1: Linear + BN + ReLU; later levels: FPS keeps
max(1, M / stride) points, each groups its k nearest points of the previous level as
[p_j - p_i, x_j], Linear (no bias) + BN + ReLU, max over the group), then ``blocks[i]`` Point
Transformer blocks (Linear, BN, ReLU, vector attention over the level's kNN graph, BN, ReLU,
Linear, BN, + residual, ReLU). The input features are the xyz coordinates.
Decoder, coarse to fine: the coarsest level's head transition (concat each feature with a
Linear + ReLU of the level mean, Linear + BN + ReLU), then per finer level a transition up
(Linear + BN + ReLU of the fine skip features + inverse-distance interpolation of Linear + BN +
ReLU of the coarse ones) and one block; the output head is Linear + BN + ReLU + Linear -> 64.

Each level's kNN graph is computed once and shared by its blocks; k is clamped to the level's
point count. Memory is O(B N k C) per layer (use a modest k such as 16). Batch norms make the
training forward need more than one point per channel at the coarsest level (B * M > 1).

``PT_PAPER``: the authors' segmentation network (planes 32, 64, 128, 256, 512; blocks 2, 3, 4,
6, 3; strides 1, 4, 4, 4, 4; share planes 8) with k = 16 everywhere.
``PT_LITE``: four levels of half the width (16, 32, 64, 128), one block each.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.checks import check_points
from model.layers.point_ops import farthest_point_sample, gather_points, interpolate_features, knn
from model.layers.vector_attention import PointBatchNorm, PointTransformerLayer


@dataclass(frozen=True)
class PointTransformerSpec:
    planes: tuple[int, ...] = (32, 64, 128, 256, 512)
    blocks: tuple[int, ...] = (2, 3, 4, 6, 3)
    strides: tuple[int, ...] = (1, 4, 4, 4, 4)
    k: int = 16
    share: int = 8
    out_dim: int = 64


PT_PAPER = PointTransformerSpec()
PT_LITE = PointTransformerSpec(planes=(16, 32, 64, 128), blocks=(1, 1, 1, 1), strides=(1, 4, 4, 4))


def _lbr(c_in: int, c_out: int, bias: bool = True) -> nn.Sequential:
    """Linear, BN, ReLU on (..., C)."""
    return nn.Sequential(nn.Linear(c_in, c_out, bias=bias), PointBatchNorm(c_out), nn.ReLU(inplace=True))


class PointTransformerBlock(nn.Module):
    """x (B, M, C), pos (B, M, 3), nbr (B, M, k) -> (B, M, C)."""

    def __init__(self, dim: int, share: int) -> None:
        super().__init__()
        self.linear1 = nn.Linear(dim, dim, bias=False)
        self.bn1 = PointBatchNorm(dim)
        self.attn = PointTransformerLayer(dim, share)
        self.bn2 = PointBatchNorm(dim)
        self.linear3 = nn.Linear(dim, dim, bias=False)
        self.bn3 = PointBatchNorm(dim)

    def forward(self, x: torch.Tensor, pos: torch.Tensor, nbr: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.linear1(x)))
        y = torch.relu(self.bn2(self.attn(y, pos, nbr)))
        y = self.bn3(self.linear3(y))
        return torch.relu(x + y)


class TransitionDown(nn.Module):
    """(pos (B, M, 3), x (B, M, C_in)) -> (pos' (B, M', 3), x' (B, M', C_out)), M' = max(1, M / stride)."""

    def __init__(self, c_in: int, c_out: int, stride: int, k: int) -> None:
        super().__init__()
        self.stride, self.k = stride, k
        self.mlp = _lbr(c_in if stride == 1 else 3 + c_in, c_out, bias=False)

    def forward(self, pos: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.stride == 1:
            return pos, self.mlp(x)
        m = max(1, pos.shape[1] // self.stride)
        new_pos = gather_points(pos, farthest_point_sample(pos, m))  # (B, M', 3)
        nbr, _ = knn(new_pos, pos, min(self.k, pos.shape[1]))  # (B, M', k)
        grouped = torch.cat([gather_points(pos, nbr) - new_pos[:, :, None], gather_points(x, nbr)], -1)
        return new_pos, self.mlp(grouped).amax(2)  # (B, M', C_out)


class TransitionUp(nn.Module):
    """Head form (``c_coarse=None``): x (B, M, C) -> (B, M, C). Otherwise fine skip + interpolated coarse."""

    def __init__(self, c_fine: int, c_coarse: int | None = None) -> None:
        super().__init__()
        self.head = c_coarse is None
        if self.head:
            self.linear2 = nn.Sequential(nn.Linear(c_fine, c_fine), nn.ReLU(inplace=True))
            self.linear1 = _lbr(2 * c_fine, c_fine)
        else:
            self.linear1 = _lbr(c_fine, c_fine)
            self.linear2 = _lbr(c_coarse, c_fine)

    def forward(self, fine_pos: torch.Tensor, fine_x: torch.Tensor, coarse_pos: torch.Tensor | None = None,
                coarse_x: torch.Tensor | None = None) -> torch.Tensor:
        if self.head:
            g = self.linear2(fine_x.mean(1, keepdim=True)).expand_as(fine_x)  # (B, M, C)
            return self.linear1(torch.cat([fine_x, g], -1))
        return self.linear1(fine_x) + interpolate_features(coarse_pos, self.linear2(coarse_x), fine_pos)


class PointTransformer(nn.Module):
    """(B, N, 3) -> (B, N, spec.out_dim)."""

    def __init__(self, spec: PointTransformerSpec = PT_PAPER) -> None:
        super().__init__()
        if not len(spec.planes) == len(spec.blocks) == len(spec.strides) or spec.strides[0] != 1:
            raise ValueError(f"PointTransformer: planes, blocks, strides must align, stride 1 first: {spec}")
        self.spec = spec
        self.out_channels = spec.out_dim
        self.downs = nn.ModuleList()
        self.enc_blocks = nn.ModuleList()
        c_in = 3
        for c, n, s in zip(spec.planes, spec.blocks, spec.strides, strict=True):
            self.downs.append(TransitionDown(c_in, c, s, spec.k))
            self.enc_blocks.append(nn.ModuleList(PointTransformerBlock(c, spec.share) for _ in range(n)))
            c_in = c
        p = spec.planes
        fine_to_coarse = [TransitionUp(p[i], p[i + 1]) for i in range(len(p) - 1)]
        self.ups = nn.ModuleList([TransitionUp(p[-1]), *reversed(fine_to_coarse)])  # coarse to fine
        self.dec_blocks = nn.ModuleList(PointTransformerBlock(c, spec.share) for c in reversed(p))
        self.head = nn.Sequential(_lbr(p[0], spec.out_dim), nn.Linear(spec.out_dim, spec.out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        check_points(points, "PointTransformer")
        pos, x = points, points
        levels = []  # (pos (B, M, 3), x (B, M, C), nbr (B, M, k)) from fine to coarse
        for down, blocks in zip(self.downs, self.enc_blocks, strict=True):
            pos, x = down(pos, x)
            nbr, _ = knn(pos, pos, min(self.spec.k, pos.shape[1]))
            for blk in blocks:
                x = blk(x, pos, nbr)
            levels.append((pos, x, nbr))
        pos, x, nbr = levels[-1]
        x = self.dec_blocks[0](self.ups[0](pos, x), pos, nbr)
        finer = reversed(levels[:-1])
        for up, blk, (f_pos, f_x, f_nbr) in zip(self.ups[1:], self.dec_blocks[1:], finer, strict=True):
            x = blk(up(f_pos, f_x, pos, x), f_pos, f_nbr)
            pos = f_pos
        return self.head(x)  # (B, N, 64)
