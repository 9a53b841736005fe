"""Bilinear upsampling evaluated only at chosen output pixels.

``upsample_at(x, index, size)`` equals
``F.interpolate(x, size=size, mode="bilinear", align_corners=False).flatten(2).gather(2, index)``
without building the full-resolution map: for output row r the source row is
(r + 0.5) * h / H - 0.5, clamped at 0 (PyTorch's rule), blended between its floor and the next
row (the last row repeats); likewise for columns. Conventions: x (B, C, h, w); index (B, N) long,
row-major into the H x W output grid; result (B, C, N).
"""

from __future__ import annotations

import torch


def _source(dst: torch.Tensor, n_in: int, n_out: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Output coordinates -> (lower source index, upper source index, weight of the upper one)."""
    src = ((dst.to(torch.float32) + 0.5) * (n_in / n_out) - 0.5).clamp_min(0.0)
    lo = src.to(torch.long)  # floor, src >= 0
    hi = (lo + 1).clamp_max(n_in - 1)
    return lo, hi, src - lo


def upsample_at(x: torch.Tensor, index: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """x (B, C, h, w), index (B, N) into an H x W grid -> (B, C, N)."""
    b, c, h, w = x.shape
    out_h, out_w = size
    if index.shape[0] != b or index.dim() != 2:
        raise ValueError(f"upsample_at: expected index (B={b}, N), got {tuple(index.shape)}")
    r0, r1, fr = _source(index // out_w, h, out_h)  # (B, N) each
    c0, c1, fc = _source(index % out_w, w, out_w)
    flat = x.flatten(2)  # (B, C, h*w)

    def at(r: torch.Tensor, col: torch.Tensor) -> torch.Tensor:
        return torch.gather(flat, 2, (r * w + col)[:, None, :].expand(-1, c, -1))  # (B, C, N)

    fr, fc = fr.to(x.dtype)[:, None, :], fc.to(x.dtype)[:, None, :]
    top = at(r0, c0) * (1 - fc) + at(r0, c1) * fc
    bottom = at(r1, c0) * (1 - fc) + at(r1, c1) * fc
    return top * (1 - fr) + bottom * fr
