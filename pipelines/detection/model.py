"""torchvision's Mask R-CNN with a ResNet-FPN backbone, built from a ``detector:`` config section.

Classes: 0 = background (distractors and the room too), 1..K = the config's category set
(``datagen.categories``; the NOCS six: bottle, bowl, camera, can, laptop, mug), so the network has K + 1
classes. Nothing is fetched: the network starts
from scratch (GroupNorm in the backbone) or from a torchvision weights file the user names
(``detector.weights``: a Mask R-CNN state dict, whose class-specific heads are re-initialised when
their class count differs, or an ImageNet ResNet state dict for the backbone).

Precision: bfloat16 runs only inside the network's blocks (``use_autocast``: backbone + FPN, RPN
head, box head, mask head and mask predictor), whose outputs are cast back to fp32. Anchors, box
decoding, the box predictor and the losses stay fp32: torchvision decodes proposals in the dtype of the regression
output, and bf16 has 2-pixel steps at x = 300, which gives degenerate proposals and a NaN box
loss within a few dozen steps when the whole forward runs under autocast.

Input size: a frame is scaled by ``input_scale`` (aspect kept) to fit ``width`` x ``height`` before
the network, in training and inference alike; torchvision's transform only normalises and batches
(its resize is switched off, so a portrait frame is not rescaled a second time).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import torch
from torch import nn
from torchvision.models.detection.transform import GeneralizedRCNNTransform

from common.errors import UserError
from datagen.categories import NOCS
from pipelines.config import DetectorConfig

NUM_CLASSES = len(NOCS) + 1  # the NOCS six + background; a set of K categories has K + 1
_HEADS = ("roi_heads.box_predictor.", "roi_heads.mask_predictor.mask_fcn_logits.")


def input_scale(height: int, width: int, cfg: DetectorConfig) -> float:
    """The factor that fits a height x width frame into cfg.width x cfg.height, aspect kept."""
    if height < 1 or width < 1:
        raise ValueError(f"image size must be positive, got {height} x {width}")
    return min(cfg.width / width, cfg.height / height)


def _norm_layer(kind: str):
    from torchvision.ops import FrozenBatchNorm2d

    if kind == "group":
        return lambda c: nn.GroupNorm(32, c)
    return {"batch": nn.BatchNorm2d, "frozen_batch": FrozenBatchNorm2d}[kind]


def _backbone(cfg: DetectorConfig, trainable: int) -> nn.Module:
    """ResNet + FPN, as torchvision's resnet_fpn_backbone builds it (same state-dict names), with
    ``fpn_channels`` output channels (torchvision fixes 256)."""
    import torchvision
    from torchvision.models.detection.backbone_utils import BackboneWithFPN
    from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

    body = getattr(torchvision.models, cfg.backbone)(weights=None, norm_layer=_norm_layer(cfg.resolved_norm))
    train = ["layer4", "layer3", "layer2", "layer1", "conv1"][:trainable] + (["bn1"] if trainable == 5 else [])
    for name, p in body.named_parameters():
        if not any(name.startswith(t) for t in train):
            p.requires_grad_(False)
    c = body.inplanes // 8  # layer1's output channels: 64 (resnet18 / 34), 256 (resnet50 / 101)
    return BackboneWithFPN(body, {"layer1": "0", "layer2": "1", "layer3": "2", "layer4": "3"}, [c, 2 * c, 4 * c, 8 * c],
                           cfg.fpn_channels, extra_blocks=LastLevelMaxPool())


def build_detector(cfg: DetectorConfig, load_weights: bool = True, num_classes: int = NUM_CLASSES) -> nn.Module:
    """The Mask R-CNN of ``cfg`` (weights from ``cfg.weights`` when given and ``load_weights``: a resumed or
    loaded checkpoint holds every tensor). Initialisation draws from torch's global generator
    (torchvision's modules do): seed it first for a reproducible network."""
    from torchvision.models.detection import MaskRCNN
    from torchvision.models.detection.anchor_utils import AnchorGenerator

    # from scratch every stage trains; from weights, torchvision's recipe freezes the stem and layer1
    trainable = 3 if cfg.weights and cfg.resolved_norm == "frozen_batch" else 5
    anchors = AnchorGenerator(tuple((s,) for s in cfg.anchor_sizes), ((0.5, 1.0, 2.0),) * len(cfg.anchor_sizes))
    side = min(cfg.width, cfg.height)
    net = MaskRCNN(_backbone(cfg, trainable), num_classes=num_classes, min_size=side,
                   max_size=max(cfg.width, cfg.height), rpn_anchor_generator=anchors,
                   rpn_post_nms_top_n_train=cfg.rpn_post_nms_train, rpn_pre_nms_top_n_train=2 * cfg.rpn_post_nms_train,
                   box_batch_size_per_image=cfg.box_batch_per_image, box_detections_per_img=cfg.max_detections,
                   box_score_thresh=0.05)
    # frames arrive scaled by input_scale (data.scale_image); torchvision's transform then only normalises
    # and batches: its own resize would rescale a frame of the other orientation
    net.transform = _NormaliseOnly(side, max(cfg.width, cfg.height), net.transform.image_mean,
                                   net.transform.image_std)
    if cfg.weights and load_weights:
        load_weights_file(net, cfg.weights)
    return net


class _NormaliseOnly(GeneralizedRCNNTransform):
    """torchvision's detection transform without its resize (postprocess then maps sizes 1:1)."""

    def resize(self, image, target=None):
        return image, target


def load_weights_file(net: nn.Module, path: str | Path) -> str:
    """Loads a torchvision weights file into ``net``; returns what was loaded. UserError when nothing fits."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"detector.weights: file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for a damaged or foreign file
        raise UserError(f"detector.weights: {path} is not a torch state dict ({type(e).__name__})") from None
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    if not isinstance(state, dict) or not state:
        raise UserError(f"detector.weights: {path} holds no state dict")
    mine = net.state_dict()
    if any(k.startswith("backbone.body.") for k in state):  # a whole Mask R-CNN
        target, what = state, "Mask R-CNN"
    elif "conv1.weight" in state and "layer1.0.conv1.weight" in state:  # an ImageNet ResNet
        target, what = {f"backbone.body.{k}": v for k, v in state.items() if not k.startswith("fc.")}, "ResNet backbone"
    else:
        raise UserError(f"detector.weights: {path} is neither a torchvision Mask R-CNN nor a ResNet state dict")
    fit = {k: v for k, v in target.items() if k in mine and tuple(v.shape) == tuple(mine[k].shape)}
    misfit = [k for k in target if k in mine and k not in fit and not k.startswith(_HEADS)]
    if misfit:
        raise UserError(f"detector.weights: {path} does not fit detector.backbone (first mismatch: {misfit[0]} "
                        f"{tuple(target[misfit[0]].shape)} vs {tuple(mine[misfit[0]].shape)})")
    # every tensor of the file has its place, and the part it covers is covered whole (a ResNet-34 file
    # into a ResNet-18 would otherwise load its first blocks and drop the rest without a word)
    part = "backbone.body." if what == "ResNet backbone" else ""
    extra = [k for k in target if k not in mine and not k.endswith("num_batches_tracked")]
    missing = [k for k in mine if k.startswith(part) and k not in target and not k.startswith(_HEADS)
               and not k.endswith("num_batches_tracked")]
    if extra or missing:
        how = f"unexpected tensor {extra[0]}" if extra else f"missing tensor {missing[0]}"
        raise UserError(f"detector.weights: {path} does not fit detector.backbone ({how})")
    if not fit:
        raise UserError(f"detector.weights: no tensor of {path} fits this detector")
    net.load_state_dict(fit, strict=False)
    return f"{what}: {len(fit)} of {len(mine)} tensors from {path}"


def _to_float(out):
    if torch.is_tensor(out):
        return out.float()
    if isinstance(out, dict):
        return OrderedDict((k, _to_float(v)) for k, v in out.items())
    if isinstance(out, (list, tuple)):
        return type(out)(_to_float(v) for v in out)
    return out


def use_autocast(net: nn.Module, dtype: torch.dtype | None, device_type: str) -> nn.Module:
    """Runs the convolutional and MLP parts of ``net`` (backbone + FPN, RPN head, box head, mask head and predictor)
    under autocast to ``dtype`` (None: fp32), their outputs cast back to fp32 before anchors, box
    decoding, the predictors and the losses. Weights stay fp32; the state dict is unchanged."""
    for module in (net.backbone, net.rpn.head, net.roi_heads.box_head, net.roi_heads.mask_head,
                   net.roi_heads.mask_predictor):
        module.__dict__.pop("forward", None)  # the class's own forward again
        if dtype is None:
            continue
        inner = module.forward

        def forward(*args, inner=inner):
            with torch.autocast(device_type, dtype=dtype):
                out = inner(*args)
            return _to_float(out)

        module.forward = forward
    return net
