"""SPD's training losses, used unchanged by 6D-ViT, and their weighted total.

Conventions: per-sample tensors batched first. assign logits A (B, N, Nc); deform D (B, Nc, 3);
prior (B, Nc, 3); ground-truth model points (B, M, 3); ground-truth NOCS of the observed points
(B, N, 3). Every loss is a scalar averaged over the batch.

- ``chamfer_distance(P, Q)``: mean_i min_j |p_i - q_j|^2 + mean_j min_i |p_i - q_j|^2 (squared
  nearest-neighbour distances, both directions), averaged over the batch. Nearest neighbours are
  found without autograd in chunks of rows (at most ``chunk`` x M distances per sample at once),
  then the squared distances to them are recomputed with autograd: the same value and gradient
  as the dense formula, with O(B (N + M)) autograd memory.
- ``correspondence_loss``: d = |m - m_gt| per coordinate; 5 d^2 where d <= 0.1, d - 0.05 above
  (SPD's smooth L1 with beta 0.1); summed over xyz, averaged over points and batch.
- ``deformation_loss``: mean over prior points of ||D_i||_2 (not squared).
- ``entropy_loss``: mean over points of -sum_j a_ij log a_ij with a = softmax(A), via log_softmax.
- ``assignment_cross_entropy`` (not in SPD or 6D-ViT; weight ``ce``, 0 by default): cross-entropy of
  each row of softmax(A) against the index of the reconstructed model's point (prior + D, no
  gradient) nearest that point's ground-truth NOCS: a direct signal to each assignment row even
  while the rows are nearly uniform, where the correspondence loss moves the mean of a diffuse row.

``LossWeights`` defaults to the paper's lambda = (cd 5.0, cor 1.0, deform 1.0, spar 1e-4); SPD's
code uses deform 0.01 (``LossWeights.spd()`` or ``deform: 0.01`` in a config).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from model.config import LossWeights
from model.outputs import NetOutput


class LossTerms(NamedTuple):
    """The weighted total and the unweighted terms, all scalar tensors."""

    total: torch.Tensor
    cd: torch.Tensor
    cor: torch.Tensor
    deform: torch.Tensor
    spar: torch.Tensor
    ce: torch.Tensor


def _check_cloud(x: torch.Tensor, name: str) -> None:
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name}: expected (B, N, 3), got {tuple(x.shape)}")


@torch.no_grad()
def _nearest(src: torch.Tensor, dst: torch.Tensor, chunk: int) -> torch.Tensor:
    """For src (B, N, 3), dst (B, M, 3): index (B, N) of each src point's nearest dst point."""
    dst_sq = (dst * dst).sum(-1)[:, None, :]  # (B, 1, M)
    parts = []
    for start in range(0, src.shape[1], chunk):
        s = src[:, start:start + chunk]  # (B, n', 3)
        d2 = torch.baddbmm(dst_sq, s, dst.transpose(1, 2), alpha=-2.0)  # |s|^2 is constant per row
        parts.append(d2.argmin(-1))
    return torch.cat(parts, 1)


def _nn_sq_dist(src: torch.Tensor, dst: torch.Tensor, chunk: int) -> torch.Tensor:
    """Squared distance (B, N) from each src point to its nearest dst point, differentiable."""
    idx = _nearest(src, dst, chunk)
    nearest = torch.gather(dst, 1, idx[..., None].expand(-1, -1, 3))  # (B, N, 3)
    return ((src - nearest) ** 2).sum(-1)


def chamfer_distance(pred: torch.Tensor, gt: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """pred (B, N, 3), gt (B, M, 3) -> scalar."""
    _check_cloud(pred, "chamfer_distance pred")
    _check_cloud(gt, "chamfer_distance gt")
    if pred.shape[0] != gt.shape[0]:
        raise ValueError(f"chamfer_distance: batch sizes differ, {tuple(pred.shape)} vs {tuple(gt.shape)}")
    if chunk < 1:
        raise ValueError(f"chamfer_distance: chunk must be positive, got {chunk}")
    return _nn_sq_dist(pred, gt, chunk).mean() + _nn_sq_dist(gt, pred, chunk).mean()


def correspondence_loss(nocs_pred: torch.Tensor, nocs_gt: torch.Tensor, beta: float = 0.1) -> torch.Tensor:
    """nocs_pred, nocs_gt (B, N, 3) -> scalar. Quadratic d^2 / (2 beta) up to beta, then d - beta / 2."""
    _check_cloud(nocs_pred, "correspondence_loss nocs_pred")
    if nocs_gt.shape != nocs_pred.shape:
        raise ValueError(f"correspondence_loss: expected nocs_gt {tuple(nocs_pred.shape)}, got "
                         f"{tuple(nocs_gt.shape)}")
    d = (nocs_pred - nocs_gt).abs()
    per = torch.where(d > beta, d - beta / 2, d * d / (2 * beta))
    return per.sum(-1).mean()


def deformation_loss(deform: torch.Tensor) -> torch.Tensor:
    """deform (B, Nc, 3) -> mean L2 norm (a zero deformation gets a zero gradient)."""
    _check_cloud(deform, "deformation_loss")
    return torch.linalg.vector_norm(deform, dim=-1).mean()


def entropy_loss(assign: torch.Tensor) -> torch.Tensor:
    """assign logits (B, N, Nc) -> mean entropy of the rows of softmax(A)."""
    if assign.dim() != 3:
        raise ValueError(f"entropy_loss: expected assign logits (B, N, Nc), got {tuple(assign.shape)}")
    log_p = F.log_softmax(assign, dim=-1)
    return -(log_p.exp() * log_p).sum(-1).mean()


def assignment_cross_entropy(log_p: torch.Tensor, model: torch.Tensor, nocs_gt: torch.Tensor) -> torch.Tensor:
    """log softmax(A) (B, N, Nc), model (B, Nc, 3), nocs_gt (B, N, 3) -> mean over points of -log p[target].

    target = the index of the model point nearest each ground-truth NOCS point (found without autograd).
    """
    if log_p.dim() != 3 or model.shape != (log_p.shape[0], log_p.shape[2], 3) or \
            nocs_gt.shape != (log_p.shape[0], log_p.shape[1], 3):
        raise ValueError(f"assignment_cross_entropy: expected log_p (B, N, Nc), model (B, Nc, 3), nocs_gt (B, N, 3), "
                         f"got {tuple(log_p.shape)}, {tuple(model.shape)}, {tuple(nocs_gt.shape)}")
    with torch.no_grad():
        target = torch.cdist(nocs_gt.float(), model.float()).argmin(-1)  # (B, N)
    return -log_p.gather(2, target[..., None]).mean()


def total_loss(out: NetOutput, prior: torch.Tensor, model_gt: torch.Tensor, nocs_gt: torch.Tensor,
               weights: LossWeights = LossWeights()) -> LossTerms:
    """Weighted sum of the losses for the network output ``out``; returns it with its terms.

    prior (B, Nc, 3), model_gt (B, M, 3) the ground-truth model points, nocs_gt (B, N, 3).
    """
    assign, deform = out
    if assign.dim() != 3 or deform.dim() != 3 or assign.shape[2] != deform.shape[1]:
        raise ValueError(f"total_loss: expected assign (B, N, Nc) and deform (B, Nc, 3), got "
                         f"{tuple(assign.shape)} and {tuple(deform.shape)}")
    if prior.shape != deform.shape:
        raise ValueError(f"total_loss: expected prior {tuple(deform.shape)}, got {tuple(prior.shape)}")
    log_p = F.log_softmax(assign, dim=-1)  # (B, N, Nc), shared by the NOCS estimate and the entropy
    p = log_p.exp()
    model = prior + deform  # (B, Nc, 3)
    nocs = p @ model  # (B, N, 3)
    cd = chamfer_distance(model, model_gt)
    cor = correspondence_loss(nocs, nocs_gt)
    de = deformation_loss(deform)
    spar = -(p * log_p).sum(-1).mean()
    ce = assignment_cross_entropy(log_p, model, nocs_gt)
    total = weights.cd * cd + weights.cor * cor + weights.deform * de + weights.spar * spar + weights.ce * ce
    return LossTerms(total, cd, cor, de, spar, ce)
