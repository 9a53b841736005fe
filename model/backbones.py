"""The backbone registry: name -> builder, one mapping for each branch (as timm keeps its model names).

``RGB_BACKBONES[name](variant, img_size)`` builds an RGB backbone, (B, 3, S, S) -> (B, 32, S, S);
``POINT_BACKBONES[name](variant, k)`` a point backbone, (B, N, 3) -> (B, N, 64). ``variant`` is ``paper``
or ``lite`` (``model.registry`` says what each is). These mappings are where the names live: the config's
check (``model.config``), the model summary and the tests read them here. A builder imports its network
when called, so reading a config never imports torch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any


def _pixelformer(variant: str, img_size: int) -> Any:
    from model.pixelformer import PIXELFORMER_LITE, PIXELFORMER_PAPER, Pixelformer

    return Pixelformer(PIXELFORMER_LITE if variant == "lite" else PIXELFORMER_PAPER)


def _psp(variant: str, img_size: int) -> Any:
    from model.psp import PSP_LITE, PSP_PAPER, PSPNet

    return PSPNet(PSP_LITE if variant == "lite" else PSP_PAPER)


def _pvt(variant: str, img_size: int) -> Any:
    from model.pvt import PVT, PVT_LITE, PVT_PAPER

    return PVT(PVT_LITE if variant == "lite" else PVT_PAPER, img_size=img_size)


def _pointformer(variant: str, k: int) -> Any:
    from model.pointformer import POINTFORMER_LITE, POINTFORMER_PAPER, Pointformer

    return Pointformer(POINTFORMER_LITE if variant == "lite" else POINTFORMER_PAPER)


def _point_mlp(variant: str, k: int) -> Any:
    from model.point_mlp import POINT_MLP_LITE, POINT_MLP_PAPER, PointMLP

    return PointMLP(POINT_MLP_LITE if variant == "lite" else POINT_MLP_PAPER)


def _point_transformer(variant: str, k: int) -> Any:
    from model.point_transformer import PT_LITE, PT_PAPER, PointTransformer

    return PointTransformer(replace(PT_LITE if variant == "lite" else PT_PAPER, k=k))


# 6D-ViT's Pixelformer, SPD's PSPNet, PVT v1 with Table I's settings
RGB_BACKBONES: dict[str, Callable[[str, int], Any]] = {"pixelformer": _pixelformer, "psp": _psp, "pvt": _pvt}
# 6D-ViT's Pointformer, SPD's shared MLP, Point Transformer
POINT_BACKBONES: dict[str, Callable[[str, int], Any]] = {"pointformer": _pointformer, "mlp": _point_mlp,
                                                        "pt": _point_transformer}
