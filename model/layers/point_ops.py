"""Neighbourhood operations on point clouds in plain PyTorch (no compiled extension).

Conventions: points (B, N, 3), features (B, N, C) (channels last), neighbour indices (B, M, k)
into the reference set. Index computations run without autograd: they pick points, they are
not differentiated through.

- ``knn``: k nearest reference points of every query by squared Euclidean distance, computed in
  chunks of queries so that at most ``max_elems`` distances exist at once (memory bounded for
  any N). Ties are broken by ``torch.topk``.
- ``farthest_point_sample``: iterative farthest-point sampling starting at point 0. The loop runs
  over the samples (inherently sequential), each step vectorised over batch and points.
- ``gather_points``: features at neighbour indices.
- ``interpolate_features``: inverse-distance weighting of the 3 nearest coarse points (Point
  Transformer's transition up; weights 1 / (distance + 1e-8), normalised).
"""

from __future__ import annotations

import torch


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, *S) long -> (B, *S, C)."""
    b, _, c = x.shape
    flat = idx.reshape(b, -1, 1).expand(-1, -1, c)  # (B, prod(S), C)
    return torch.gather(x, 1, flat).view(*idx.shape, c)


@torch.no_grad()
def knn(query: torch.Tensor, ref: torch.Tensor, k: int, max_elems: int = 1 << 22
        ) -> tuple[torch.Tensor, torch.Tensor]:
    """query (B, M, 3), ref (B, N, 3) -> (indices (B, M, k), squared distances (B, M, k)), nearest first."""
    if query.dim() != 3 or ref.dim() != 3 or query.shape[0] != ref.shape[0] or query.shape[2] != ref.shape[2]:
        raise ValueError(f"knn: expected query (B, M, D) and ref (B, N, D), got {tuple(query.shape)} and "
                         f"{tuple(ref.shape)}")
    b, m, _ = query.shape
    n = ref.shape[1]
    if not 1 <= k <= n:
        raise ValueError(f"knn: k must be in 1..{n}, got {k}")
    chunk = max(1, max_elems // max(1, b * n))
    ref_sq = (ref * ref).sum(-1)[:, None, :]  # (B, 1, N)
    idx_parts, dist_parts = [], []
    for start in range(0, m, chunk):
        q = query[:, start:start + chunk]  # (B, m', 3)
        d2 = torch.baddbmm(ref_sq, q, ref.transpose(1, 2), alpha=-2.0) + (q * q).sum(-1, keepdim=True)
        d2, idx = d2.clamp_min_(0.0).topk(k, dim=-1, largest=False)  # (B, m', k)
        idx_parts.append(idx)
        dist_parts.append(d2)
    return torch.cat(idx_parts, 1), torch.cat(dist_parts, 1)


@torch.no_grad()
def farthest_point_sample(points: torch.Tensor, m: int) -> torch.Tensor:
    """points (B, N, 3) -> indices (B, m) long; the first sample is point 0."""
    b, n, _ = points.shape
    if not 1 <= m <= n:
        raise ValueError(f"farthest_point_sample: m must be in 1..{n}, got {m}")
    idx = torch.zeros(b, m, dtype=torch.long, device=points.device)
    nearest = torch.full((b, n), float("inf"), dtype=points.dtype, device=points.device)
    farthest = torch.zeros(b, dtype=torch.long, device=points.device)
    rows = torch.arange(b, device=points.device)
    for i in range(m):
        idx[:, i] = farthest
        centre = points[rows, farthest][:, None, :]  # (B, 1, 3)
        nearest = torch.minimum(nearest, ((points - centre) ** 2).sum(-1))
        farthest = nearest.argmax(-1)
    return idx


def interpolate_features(coarse_pos: torch.Tensor, coarse_feat: torch.Tensor, fine_pos: torch.Tensor
                         ) -> torch.Tensor:
    """coarse (B, M, 3) with features (B, M, C), fine points (B, N, 3) -> (B, N, C)."""
    k = min(3, coarse_pos.shape[1])
    idx, d2 = knn(fine_pos, coarse_pos, k)  # (B, N, k)
    w = 1.0 / (d2.sqrt() + 1e-8)
    w = w / w.sum(-1, keepdim=True)  # (B, N, k)
    return (gather_points(coarse_feat, idx) * w[..., None]).sum(2)
