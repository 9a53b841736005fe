"""Convolutional feed-forward network (Pixelformer's C-FFN).

Conventions: maps (B, C, H, W). 1x1 conv C -> hidden, 3x3 conv hidden -> hidden (padding 1),
GELU, 1x1 conv hidden -> C; every conv has a bias. The paper's 3x3 conv is a full convolution
(9 hidden^2 weights, most of Pixelformer's parameters); ``depthwise=True`` makes it a depthwise
one (9 hidden weights, SegFormer's Mix-FFN), which the lite variant uses.

With the full 3x3 conv the forward computes the same function in a cheaper order
(``model.layers.composed``). Nothing non-linear lies between the 1x1 conv (W1, b1) and the 3x3
conv (W, b), so the pair is one 3x3 conv C -> hidden with the composed weight W . W1
(hidden x C x 3 x 3), plus a bias map: the zero padding pads the 1x1 conv's output, b1 included,
so at the map's border the taps that fall outside drop their share of W . b1. Per position that
is 9 C hidden multiply-adds instead of C hidden + 9 hidden^2 (8 x fewer at the paper's ratio 8,
4 x at ratio 4); composing costs 9 hidden^2 (C + 1). The parameters, their names and count stay
those of the two layers; ``forward_reference`` evaluates the plain order.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.layers.composed import KeptComposition, composition_pays, reusable


class ConvFFN(nn.Module):
    """(B, C, H, W) -> (B, C, H, W)."""

    def __init__(self, dim: int, hidden: int, depthwise: bool = False) -> None:
        super().__init__()
        self.dim, self.hidden = dim, hidden
        self.fc1 = nn.Conv2d(dim, hidden, 1)
        self.conv = nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden if depthwise else 1)
        self.fc2 = nn.Conv2d(hidden, dim, 1)
        self._kept = KeptComposition()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or x.shape[1] != self.dim:
            raise ValueError(f"ConvFFN: expected (B, {self.dim}, H, W), got {tuple(x.shape)}")
        return self.fc2(F.gelu(self.hidden_map(x)))

    def hidden_map(self, x: torch.Tensor) -> torch.Tensor:
        """The 3x3 conv's output, before the GELU: (B, hidden, H, W)."""
        b, _, h, w = x.shape
        params = (self.fc1.weight, self.fc1.bias, self.conv.weight, self.conv.bias)
        reused = reusable(params)
        if not self.composes(b * h * w, reused):
            return self.conv(self.fc1(x))
        weight, bias_map = self._kept.get(params, (h, w), lambda: self._compose(h, w), reused)
        y = F.conv2d(x, weight, None, padding=1)  # (B, hidden, H, W), bf16 under autocast
        return y + bias_map.to(y.dtype)

    def composes(self, positions: int, reused: bool) -> bool:
        """Whether the forward runs the composed conv at ``positions`` = B * H * W."""
        c, k = self.dim, self.hidden
        return self.conv.groups == 1 and composition_pays(positions, k * (c + 9 * k), 9 * k * c,
                                                          9 * k * k * (c + 1), reused)

    def forward_reference(self, x: torch.Tensor) -> torch.Tensor:
        """The same function in the plain order (1x1, 3x3, GELU, 1x1)."""
        return self.fc2(F.gelu(self.conv(self.fc1(x))))

    def _compose(self, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The composed weight W . W1 (hidden, C, 3, 3) and the bias map (1, hidden, h, w)."""
        # b1 rides along as one more input channel of the 1x1 conv: one product gives W . W1 and W . b1.
        w1 = torch.cat([self.fc1.weight.flatten(1), self.fc1.bias[:, None]], dim=1)  # (hidden, C + 1)
        composed = (self.conv.weight.permute(0, 2, 3, 1) @ w1).permute(0, 3, 1, 2)  # (hidden, C + 1, 3, 3)
        # Channels-first: a channels-last weight would switch the conv and all after it to channels-last maps,
        # and their backward to layout copies.
        weight, taps = composed[:, :-1].contiguous(), composed[:, -1:]  # (hidden, C, 3, 3), (hidden, 1, 3, 3)
        # Each position sums the taps that land inside the map: a depthwise conv of a map of ones.
        ones = torch.ones(1, self.hidden, h, w, dtype=taps.dtype, device=taps.device)
        return weight, F.conv2d(ones, taps, self.conv.bias, padding=1, groups=self.hidden)
