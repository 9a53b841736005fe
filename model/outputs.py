"""The network's output and what it means: NOCS estimate and reconstructed model.

Conventions: A (B, N, Nc) assignment logits (row i: observed point i over the Nc prior points),
D (B, Nc, 3) per-prior-point deformation in NOCS units, prior (B, Nc, 3).

  reconstructed model  = prior + D                      (B, Nc, 3)
  NOCS estimate        = softmax(A, dim=-1) @ (prior + D)  (B, N, 3)
"""

from __future__ import annotations

from typing import NamedTuple

import torch


class NetOutput(NamedTuple):
    """assign: logits (B, N, Nc); deform: (B, Nc, 3)."""

    assign: torch.Tensor
    deform: torch.Tensor


def _check(out: NetOutput, prior: torch.Tensor) -> None:
    a, d = out.assign, out.deform
    if a.dim() != 3 or d.dim() != 3 or d.shape[2] != 3 or a.shape[::2] != d.shape[:2]:
        raise ValueError(f"expected assign (B, N, Nc) and deform (B, Nc, 3), got {tuple(a.shape)} and "
                         f"{tuple(d.shape)}")
    if prior.shape != d.shape:
        raise ValueError(f"expected prior (B, Nc, 3) = {tuple(d.shape)}, got {tuple(prior.shape)}")


def reconstructed_model(out: NetOutput, prior: torch.Tensor) -> torch.Tensor:
    """prior + D: (B, Nc, 3)."""
    _check(out, prior)
    return prior + out.deform


def nocs_estimate(out: NetOutput, prior: torch.Tensor) -> torch.Tensor:
    """softmax(A) @ (prior + D): (B, N, 3)."""
    _check(out, prior)
    return torch.softmax(out.assign, dim=-1) @ (prior + out.deform)


def autocast_forward(net: torch.nn.Module, inputs: tuple[torch.Tensor, ...], amp: torch.dtype | None) -> NetOutput:
    """``net(*inputs)`` under autocast to ``amp`` on the inputs' device (None: as it is), its outputs in fp32, so
    that the losses and the pose recovery after it run in fp32 (``train.precision``)."""
    with torch.autocast(inputs[0].device.type, dtype=amp or torch.bfloat16, enabled=amp is not None):
        out = net(*inputs)
    return NetOutput(out.assign.float(), out.deform.float())
