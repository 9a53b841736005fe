"""Bilinear resizing: evaluated only at chosen output pixels, or as two matrix products.

``upsample_at(x, index, size)`` equals
``F.interpolate(x, size=size, mode="bilinear", align_corners=False).flatten(2).gather(2, index)``
without building the full-resolution map: for output row r the source row is
(r + 0.5) * h / H - 0.5, clamped at 0 (PyTorch's rule), blended between its floor and the next
row (the last row repeats); likewise for columns. Conventions: x (B, C, h, w); index (B, N) long,
row-major into the H x W output grid; result (B, C, N).

``resize(x, size)`` equals ``F.interpolate(x, size=size, mode="bilinear", align_corners=False)`` as
two products with the (H, h) and (W, w) interpolation matrices of the same rule (bilinear
interpolation is separable). On the CPU PyTorch's kernel copied its output between layouts and ran
slower, forward and backward, at the decoders' sizes (BENCHMARKS.md, "Speed").
"""

from __future__ import annotations

import functools

import torch


def _source(dst: torch.Tensor, n_in: int, n_out: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Output coordinates -> (lower source index, upper source index, weight of the upper one)."""
    src = ((dst.to(torch.float32) + 0.5) * (n_in / n_out) - 0.5).clamp_min(0.0)
    lo = src.to(torch.long)  # floor, src >= 0
    hi = (lo + 1).clamp_max(n_in - 1)
    return lo, hi, src - lo


@functools.lru_cache(maxsize=64)
def _matrix(n_in: int, n_out: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(n_out, n_in): row r blends source rows lo and hi of output row r. Kept, so made as a normal tensor
    even under inference mode (an inference tensor cannot enter a later graph)."""
    with torch.inference_mode(False):
        lo, hi, frac = _source(torch.arange(n_out), n_in, n_out)
        rows = torch.arange(n_out)
        m = torch.zeros(n_out, n_in, dtype=torch.float64)
        m.index_put_((rows, lo), 1 - frac.double(), accumulate=True)  # lo == hi at the last row: weights add
        m.index_put_((rows, hi), frac.double(), accumulate=True)
        return m.to(dtype=dtype, device=device)


def resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """x (B, C, h, w) -> (B, C, H, W), bilinear with half-pixel centres (align_corners=False)."""
    if x.dim() != 4:
        raise ValueError(f"resize: expected (B, C, h, w), got {tuple(x.shape)}")
    h, w = x.shape[-2:]
    if (h, w) == tuple(size):
        return x
    dtype = torch.get_autocast_dtype(x.device.type) if torch.is_autocast_enabled(x.device.type) else x.dtype
    matrix = _matrix.__wrapped__ if torch.compiler.is_compiling() else _matrix  # a traced graph holds its own
    rows, cols = matrix(h, size[0], dtype, x.device), matrix(w, size[1], dtype, x.device)
    return torch.matmul(rows, x @ cols.T)  # (B, C, H, W)


def upsample_at(x: torch.Tensor, index: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """x (B, C, h, w), index (B, N) into an H x W grid -> (B, C, N)."""
    b, c, h, w = x.shape
    out_h, out_w = size
    if index.shape[0] != b or index.dim() != 2:
        raise ValueError(f"upsample_at: expected index (B={b}, N), got {tuple(index.shape)}")
    r0, r1, fr = _source(index // out_w, h, out_h)  # (B, N) each
    c0, c1, fc = _source(index % out_w, w, out_w)
    corners = torch.stack([r0 * w + c0, r0 * w + c1, r1 * w + c0, r1 * w + c1], dim=1)  # (B, 4, N)
    # One gather of the four corners (its backward: one zero-filled map and one scatter-add, not four).
    g = torch.gather(x.flatten(2), 2, corners.flatten(1)[:, None, :].expand(-1, c, -1))  # (B, C, 4N)
    a00, a01, a10, a11 = g.view(b, c, 4, -1).unbind(2)  # (B, C, N) each
    fr, fc = fr.to(x.dtype)[:, None, :], fc.to(x.dtype)[:, None, :]
    top = a00 * (1 - fc) + a01 * fc
    bottom = a10 * (1 - fc) + a11 * fc
    return top * (1 - fr) + bottom * fr
