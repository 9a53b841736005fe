"""All-MLP decoders that fuse the stages of a pyramid (Pixelformer, PVT) or of a cascade (Pointformer).

``PixelMLPDecoder`` (paper Section III-B.2; maps (B, C, H, W), stage i at S / 2^(i+1)):
  each stage 1x1 conv C_i -> E, bilinear upsampling to S/4, concat (4E), 1x1 conv 4E -> E;
  then per ``up_dims`` entry: bilinear x2, 1x1 conv, PReLU (one parameter each); last a 1x1 conv
  to ``out_dim``. All convs have a bias. Paper: E = 256, up_dims (64, 64), out_dim 32.

  The forward computes exactly that function in a cheaper order. A 1x1 conv and bilinear
  interpolation commute (interpolation weights sum to one), and the projection of stage i,
  its slice of the fusion conv and the first "x2, conv" step's conv are one linear map, so each
  stage is mapped straight to up_dims[0] channels at its own resolution with the composed weight
  U0 F_i P_i and only then upsampled and summed: no E-channel map is made (at S = 256, batch 8,
  the E = 256 maps at S/4 and their backward were a tenth of a training step); likewise the
  second step runs its conv before the last upsampling (``forward_at``: after sampling the S/2
  map at the chosen pixels, on N points instead of (S/2)^2). The composition runs in the
  parameters' dtype, outside autocast. The parameters (and their count) are those of the
  straightforward layers; ``forward_reference`` evaluates the straightforward order, for tests.

  After the last upsampling everything is pointwise (PReLU, 1x1 conv), so ``forward_at`` gives
  the output at chosen pixels only, (B, out_dim, N), by bilinear sampling of the S/2 map at
  those pixels (``upsample_at``): the same values as ``forward`` then a gather, without the
  full-resolution tensors (at S = 256 and batch 8, 0.1-0.2 GB each, and most of the decoder's
  time).

``PointMLPDecoder`` (paper Section III-C.2; token-major (B, N, C)): each stage 1x1 conv C_i -> D, concat,
  1x1 conv 4D -> D, with bias. D = 64.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from model.layers.bilinear import resize as _resize
from model.layers.bilinear import upsample_at
from model.layers.pointwise import PointwiseConv


def _interpolate(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class PixelMLPDecoder(nn.Module):
    """Stage maps [(B, C_i, H_i, W_i)], stage 1 at S/4 -> (B, out_dim, S, S)."""

    def __init__(self, in_dims: Sequence[int], embed_dim: int = 256, up_dims: Sequence[int] = (64, 64),
                 out_dim: int = 32) -> None:
        super().__init__()
        if len(up_dims) != 2:
            raise ValueError(f"PixelMLPDecoder: up_dims must have 2 entries (S/4 -> S), got {tuple(up_dims)}")
        self.embed_dim = embed_dim
        self.proj = nn.ModuleList(nn.Conv2d(c, embed_dim, 1) for c in in_dims)
        self.fuse = nn.Conv2d(len(in_dims) * embed_dim, embed_dim, 1)
        dims = [embed_dim, *up_dims]
        self.up_convs = nn.ModuleList(nn.Conv2d(a, b, 1) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.up_acts = nn.ModuleList(nn.PReLU() for _ in up_dims)
        self.head = nn.Conv2d(dims[-1], out_dim, 1)

    def _check(self, feats: Sequence[torch.Tensor]) -> tuple[int, int]:
        if len(feats) != len(self.proj):
            raise ValueError(f"PixelMLPDecoder: expected {len(self.proj)} stage maps, got {len(feats)}")
        h, w = feats[0].shape[-2:]
        return int(h), int(w)

    def _half(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        """Everything before the second step's conv, at S/2: (B, up_dims[0], S/2, S/2)."""
        h, w = self._check(feats)  # S/4
        weights, biases = self._stage_maps()
        x = None
        for f, weight, bias in zip(feats, weights, biases, strict=True):
            y = _resize(F.conv2d(f, weight, bias), (h, w))  # (B, up_dims[0], S/4, S/4)
            x = y if x is None else x + y
        return self.up_acts[0](_resize(x, (2 * h, 2 * w)))  # (B, up_dims[0], S/2, S/2)

    def _stage_maps(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Per stage the composed 1x1 conv C_i -> up_dims[0]: U0 F_i P_i (weight) and U0 F_i b_i (bias), the
        fusion's and U0's biases folded into the last stage's."""
        e = self.embed_dim
        u0, fuse = self.up_convs[0], self.fuse
        with torch.autocast(fuse.weight.device.type, enabled=False):
            uf = u0.weight.flatten(1) @ fuse.weight.flatten(1)  # (up_dims[0], 4E)
            weights, biases = [], []
            for i, proj in enumerate(self.proj):
                ufi = uf[:, i * e:(i + 1) * e]  # (up_dims[0], E): U0 times the fusion conv's slice for stage i
                weights.append((ufi @ proj.weight.flatten(1))[:, :, None, None])  # (up_dims[0], C_i, 1, 1)
                biases.append(ufi @ proj.bias)
            biases[-1] = biases[-1] + u0.weight.flatten(1) @ fuse.bias + u0.bias
        return weights, biases

    def forward(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        x = self.up_convs[1](self._half(feats))  # (B, up_dims[1], S/2, S/2)
        s = 2 * x.shape[-1]
        return self.head(self.up_acts[1](_resize(x, (s, s))))  # (B, out_dim, S, S)

    def forward_at(self, feats: Sequence[torch.Tensor], index: torch.Tensor) -> torch.Tensor:
        """The output at pixels ``index`` (B, N) (row-major in S x S): (B, out_dim, N)."""
        x = self._half(feats)
        s = 2 * x.shape[-1]
        y = upsample_at(x, index, (s, s))  # (B, up_dims[0], N); the second conv commutes with the sampling
        y = self.up_acts[1](F.conv1d(y, self.up_convs[1].weight[:, :, :, 0], self.up_convs[1].bias))
        return F.conv1d(y, self.head.weight[:, :, :, 0], self.head.bias)

    def forward_reference(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        """The same function in the paper's order (upsample, concat, fuse; upsample, conv)."""
        h, w = self._check(feats)
        ups = [_interpolate(proj(f), (h, w)) for f, proj in zip(feats, self.proj, strict=True)]
        x = self.fuse(torch.cat(ups, dim=1))  # (B, E, S/4, S/4)
        for conv, act in zip(self.up_convs, self.up_acts, strict=True):
            h, w = 2 * h, 2 * w
            x = act(conv(_interpolate(x, (h, w))))
        return self.head(x)


class PointMLPDecoder(nn.Module):
    """Stage features [(B, N, C_i)] -> (B, N, dim)."""

    def __init__(self, in_dims: Sequence[int], dim: int = 64) -> None:
        super().__init__()
        self.proj = nn.ModuleList(PointwiseConv(c, dim) for c in in_dims)
        self.fuse = PointwiseConv(len(in_dims) * dim, dim)

    def forward(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        if len(feats) != len(self.proj):
            raise ValueError(f"PointMLPDecoder: expected {len(self.proj)} stage features, got {len(feats)}")
        x = torch.cat([p(f) for f, p in zip(feats, self.proj, strict=True)], dim=2)  # (B, N, 4D)
        return self.fuse(x)  # (B, N, D)
