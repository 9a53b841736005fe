"""The multi-source aggregation heads (SPD's DeformNet heads, unchanged in 6D-ViT) and the assembled network.

Conventions: rgb (B, 3, S, S); points (B, N, 3); choose (B, N) long, row-major pixel indices into
the S x S crop; category (B,) long in 0..n_cat-1; prior (B, Nc, 3). Point and prior-point features are
token-major, (B, N, C) and (B, Nc, C) (``model.layers.pointwise``); the RGB backbone's maps channels-first.
Output ``NetOutput(assign (B, N, Nc) logits, deform (B, Nc, 3))``.

Heads (widths of ``HEADS_PAPER``, SPD's):
- colour: pixel features gathered at ``choose`` (B, N, 32) -> 1x1 conv 32 -> 64 + ReLU.
- instance local = concat(geometry 64, colour 64) = 128; instance global: 128 -> 128 -> 1024
  (ReLU each), mean over the points.
- category local: prior 3 -> 64 -> 64 -> 64; category global: 64 -> 128 -> 1024, mean.
- assignment: concat(inst local, inst global, cat global) = 2176 -> 512 -> 256 -> n_cat * Nc,
  the instance's category's Nc rows -> (B, N, Nc).
- deformation: concat(cat local, cat global, inst global) = 2112 -> 512 -> 256 -> n_cat * 3,
  the category's 3 rows -> (B, Nc, 3); last layer's weight drawn from N(0, 1e-4^2) (SPD).
Output channels are laid out category-major (channel c * Nc + j), as in SPD, and module names and
parameter shapes (``Conv1d``'s) follow SPD's, so SPD's head weights would load.

The forward computes the same function as those layers more cheaply, with the same parameters:
the first layer of each head is split into its per-point part and its global part (one matrix-
vector product per sample instead of one per point), and the last layer only evaluates the rows
of the instance's category (1/n_cat of the work, and no (B, n_cat * Nc, N) tensor).
``MultiSourceAggregation.forward_reference`` is the straightforward SPD order, for tests.

``HEADS_LITE`` (CPU) halves the global features (512) and the head MLPs (256, 128).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from model.checks import check_crop
from model.layers.pointwise import PointwiseConv
from model.layers.shared_mlp import SharedMLP
from model.outputs import NetOutput


@dataclass(frozen=True)
class HeadSpec:
    rgb_dim: int = 32
    geo_dim: int = 64
    color_dim: int = 64
    inst_global: tuple[int, ...] = (128, 1024)
    cat_local: tuple[int, ...] = (64, 64, 64)
    cat_global: tuple[int, ...] = (128, 1024)
    assign_hidden: tuple[int, int] = (512, 256)
    deform_hidden: tuple[int, int] = (512, 256)


HEADS_PAPER = HeadSpec()
HEADS_LITE = HeadSpec(inst_global=(128, 512), cat_global=(128, 512), assign_hidden=(256, 128),
                      deform_hidden=(256, 128))


def _head(c_in: int, hidden: tuple[int, int], c_out: int) -> nn.Sequential:
    return nn.Sequential(PointwiseConv(c_in, hidden[0]), nn.ReLU(inplace=True),
                         PointwiseConv(hidden[0], hidden[1]), nn.ReLU(inplace=True),
                         PointwiseConv(hidden[1], c_out))


def _split_first_layer(conv: PointwiseConv, local: torch.Tensor, glob: torch.Tensor) -> torch.Tensor:
    """conv(concat(local, glob broadcast over L)) for local (B, L, C_l), glob (B, C_g): (B, L, C_out)."""
    w = conv.weight[:, :, 0]  # (C_out, C_l + C_g)
    c_l = local.shape[2]
    g = torch.addmm(conv.bias, glob, w[:, c_l:].t())  # (B, C_out)
    return F.linear(local, w[:, :c_l]) + g[:, None, :]


class MultiSourceAggregation(nn.Module):
    """(pixel feats (B, N, 32), geometry (B, N, 64), category (B,), prior (B, Nc, 3)) -> NetOutput."""

    def __init__(self, spec: HeadSpec = HEADS_PAPER, n_cat: int = 6, nv_prior: int = 1024) -> None:
        super().__init__()
        self.spec, self.n_cat, self.nv_prior = spec, n_cat, nv_prior
        local = spec.geo_dim + spec.color_dim
        self.instance_color = SharedMLP((spec.rgb_dim, spec.color_dim))
        self.instance_global = SharedMLP((local, *spec.inst_global))
        self.category_local = SharedMLP((3, *spec.cat_local))
        self.category_global = SharedMLP((spec.cat_local[-1], *spec.cat_global))
        globals_dim = spec.inst_global[-1] + spec.cat_global[-1]
        self.assignment = _head(local + globals_dim, spec.assign_hidden, n_cat * nv_prior)
        self.deformation = _head(spec.cat_local[-1] + globals_dim, spec.deform_hidden, n_cat * 3)

    def post_init(self, generator: torch.Generator) -> None:
        """Initialiser hook of ``model.init``: SPD draws the deformation's last weight from N(0, 1e-4^2)."""
        with torch.no_grad():
            self.deformation[4].weight.normal_(0.0, 1e-4, generator=generator)

    def _features(self, pix: torch.Tensor, geo: torch.Tensor, prior: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        inst_local = torch.cat([geo, self.instance_color(pix)], dim=2)  # (B, N, 128)
        inst_global = self.instance_global(inst_local).mean(1)  # (B, 1024)
        cat_local = self.category_local(prior)  # (B, Nc, 64)
        cat_global = self.category_global(cat_local).mean(1)  # (B, 1024)
        return inst_local, inst_global, cat_local, cat_global

    def forward(self, pix: torch.Tensor, geo: torch.Tensor, category: torch.Tensor,
                prior: torch.Tensor) -> NetOutput:
        nv = self.nv_prior
        inst_local, inst_global, cat_local, cat_global = self._features(pix, geo, prior)
        globals_a = torch.cat([inst_global, cat_global], 1)  # (B, 2048)
        a = F.relu(_split_first_layer(self.assignment[0], inst_local, globals_a))  # (B, N, h1)
        a = F.relu(self.assignment[2](a))  # (B, N, h2)
        last = self.assignment[4]
        w = last.weight[:, :, 0].view(self.n_cat, nv, -1)[category]  # (B, Nc, h2)
        bias = last.bias.view(self.n_cat, nv)[category]  # (B, Nc)
        assign = torch.baddbmm(bias[:, None, :], a, w.transpose(1, 2))  # (B, N, Nc)
        globals_d = torch.cat([cat_global, inst_global], 1)  # (B, 2048)
        d = F.relu(_split_first_layer(self.deformation[0], cat_local, globals_d))  # (B, Nc, h1)
        d = F.relu(self.deformation[2](d))  # (B, Nc, h2)
        last = self.deformation[4]
        w = last.weight[:, :, 0].view(self.n_cat, 3, -1)[category]  # (B, 3, h2)
        bias = last.bias.view(self.n_cat, 3)[category]  # (B, 3)
        deform = torch.baddbmm(bias[:, None, :], d, w.transpose(1, 2))  # (B, Nc, 3)
        return NetOutput(assign, deform)

    def forward_reference(self, pix: torch.Tensor, geo: torch.Tensor, category: torch.Tensor,
                          prior: torch.Tensor) -> NetOutput:
        """SPD's straightforward order: broadcast and concat the globals, all n_cat outputs, then pick."""
        b, n, _ = geo.shape
        nv = self.nv_prior
        inst_local, inst_global, cat_local, cat_global = self._features(pix, geo, prior)
        feat = torch.cat([inst_local, inst_global[:, None, :].expand(-1, n, -1),
                          cat_global[:, None, :].expand(-1, n, -1)], 2)  # (B, N, 2176)
        assign = self.assignment(feat).view(b, n, self.n_cat, nv)[torch.arange(b), :, category]  # (B, N, Nc)
        feat = torch.cat([cat_local, cat_global[:, None, :].expand(-1, nv, -1),
                          inst_global[:, None, :].expand(-1, nv, -1)], 2)  # (B, Nc, 2112)
        deform = self.deformation(feat).view(b, nv, self.n_cat, 3)[torch.arange(b), :, category]  # (B, Nc, 3)
        return NetOutput(assign, deform)


class DeformNet(nn.Module):
    """RGB backbone + point backbone + aggregation heads: (rgb, points, choose, category, prior) -> NetOutput.

    ``rgb_backbone``: (B, 3, S, S) -> (B, 32, S, S); ``point_backbone``: (B, N, 3) -> (B, N, 64).
    """

    def __init__(self, rgb_backbone: nn.Module, point_backbone: nn.Module,
                 heads: MultiSourceAggregation, center_points: bool = False) -> None:
        super().__init__()
        self.center_points = center_points
        self.rgb_backbone = rgb_backbone
        self.point_backbone = point_backbone
        self.heads = heads

    def _check_inputs(self, rgb: torch.Tensor, points: torch.Tensor, choose: torch.Tensor,
                      category: torch.Tensor, prior: torch.Tensor) -> None:
        check_crop(rgb, "DeformNet rgb")
        b, s = rgb.shape[0], rgb.shape[2]
        if points.dim() != 3 or points.shape[0] != b or points.shape[2] != 3:
            raise ValueError(f"DeformNet: expected points (B={b}, N, 3), got {tuple(points.shape)}")
        n = points.shape[1]
        if choose.shape != (b, n) or choose.dtype != torch.long:
            raise ValueError(f"DeformNet: expected choose (B={b}, N={n}) long, got "
                             f"{tuple(choose.shape)} {choose.dtype}")
        if n and (int(choose.min()) < 0 or int(choose.max()) >= s * s):
            raise ValueError(f"DeformNet: choose must index the {s}x{s} crop (0..{s * s - 1})")
        if category.shape != (b,) or category.dtype != torch.long:
            raise ValueError(f"DeformNet: expected category (B={b},) long, got "
                             f"{tuple(category.shape)} {category.dtype}")
        if int(category.min()) < 0 or int(category.max()) >= self.heads.n_cat:
            raise ValueError(f"DeformNet: category must be in 0..{self.heads.n_cat - 1}")
        if prior.shape != (b, self.heads.nv_prior, 3):
            raise ValueError(f"DeformNet: expected prior (B={b}, Nc={self.heads.nv_prior}, 3), got "
                             f"{tuple(prior.shape)}")

    def pixel_features(self, rgb: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
        """RGB backbone features at the chosen pixels, token-major: (B, N, 32).

        A backbone with ``features_at(rgb, choose)`` (Pixelformer, PVT) computes them directly;
        otherwise the full (B, 32, S, S) map is gathered, as SPD does.
        """
        at = getattr(self.rgb_backbone, "features_at", None)
        if callable(at):
            return at(rgb, choose).transpose(1, 2)
        emb = self.rgb_backbone(rgb).flatten(2)  # (B, 32, S*S)
        return torch.gather(emb, 2, choose[:, None, :].expand(-1, emb.shape[1], -1)).transpose(1, 2)  # (B, N, 32)

    def forward(self, rgb: torch.Tensor, points: torch.Tensor, choose: torch.Tensor, category: torch.Tensor,
                prior: torch.Tensor) -> NetOutput:
        self._check_inputs(rgb, points, choose, category, prior)
        pix = self.pixel_features(rgb, choose)  # (B, N, 32)
        if self.center_points:
            points = points - points.mean(1, keepdim=True)  # (B, N, 3), each instance about its centroid
        geo = self.point_backbone(points)  # (B, N, 64)
        return self.heads(pix, geo, category, prior)
