"""Softmax whose tiny outputs and gradients are exact zeros, so no subnormal floats reach the matmuls.

Why: the channel-wise attention sums Q K^T over all N points, so its logits span hundreds and
its softmax is nearly one-hot; most probabilities then land in float32's subnormal range
(below 1.2e-38), and so do the gradients through them. x86 CPUs handle subnormal operands in
microcode: the batched matrix products that follow ran several times slower for it (Pointformer lite's
training step). Setting the CPU's flush-to-zero
mode (``torch.set_flush_denormal``) would do the same globally; this keeps the fix local.

Values below ``TINY`` = 1e-30 are set to 0: a probability that small changes no sum of float32
terms, and a gradient that small is far below the resolution of any parameter's update. Otherwise
the forward is ``torch.softmax`` and the backward its exact formula, grad_x = a * (g - sum(a g)).
"""

from __future__ import annotations

import torch

TINY = 1e-30


class _FlushedSoftmax(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, dim: int) -> torch.Tensor:  # type: ignore[override]
        a = torch.softmax(x, dim=dim)
        a = a.masked_fill_(a < TINY, 0.0)
        ctx.save_for_backward(a)
        ctx.dim = dim
        return a

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:  # type: ignore[override]
        (a,) = ctx.saved_tensors
        g = a * (grad - (a * grad).sum(ctx.dim, keepdim=True))
        return g.masked_fill_(g.abs() < TINY, 0.0), None


def flushed_softmax(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """softmax(x, dim) with entries (and gradient entries) below 1e-30 flushed to 0; same shape as x."""
    return _FlushedSoftmax.apply(x, dim)
