"""Shapes, gradients, equivariance and input checks of the networks, at tiny sizes (CPU, seconds)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from model.deformnet import DeformNet
from model.init import init_parameters
from model.layers.bilinear import resize, upsample_at
from model.layers.cffn import ConvFFN
from model.layers.channel_attention import ChannelWiseAttention
from model.layers.composed import forget_compositions
from model.layers.ffn import PointFFN
from model.layers.flushed_softmax import flushed_softmax
from model.layers.instance_norm import InstanceNorm, TokenInstanceNorm
from model.layers.mlp_decoder import PixelMLPDecoder
from model.layers.pointwise import PointwiseConv
from model.layers.sr_attention import SpatialReductionAttention
from model.losses import total_loss
from model.outputs import NetOutput
from model.registry import (
    POINT_BACKBONES,
    RGB_BACKBONES,
    ModelConfig,
    build_model,
    build_point_backbone,
    build_rgb_backbone,
)

S, N, NC = 32, 64, 64


pytestmark = pytest.mark.usefixtures("one_thread")


def _inputs(b: int, s: int = S, n: int = N, nc: int = NC, seed: int = 0, categories=None):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randn(b, 3, s, s, generator=g)
    points = torch.randn(b, n, 3, generator=g) * 0.1
    choose = torch.randint(0, s * s, (b, n), generator=g)
    category = torch.tensor(categories) if categories is not None else torch.randint(0, 6, (b,), generator=g)
    prior = torch.rand(b, nc, 3, generator=g) - 0.5
    return rgb, points, choose, category, prior


def _tiny(rgb: str, point: str, s: int = S) -> DeformNet:
    return build_model(ModelConfig(rgb=rgb, point=point, variant="lite", img_size=s, nv_prior=NC))


def _loss(net: DeformNet, inputs, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    out = net(*inputs)
    b = inputs[0].shape[0]
    model_gt = torch.rand(b, NC, 3, generator=g) - 0.5
    nocs_gt = torch.rand(b, N, 3, generator=g) - 0.5
    return total_loss(out, inputs[4], model_gt, nocs_gt).total


@pytest.mark.parametrize("rgb", RGB_BACKBONES)
@pytest.mark.parametrize("point", POINT_BACKBONES)
def test_every_pair_builds_runs_and_trains(rgb: str, point: str) -> None:
    net = _tiny(rgb, point)
    inputs = _inputs(2)
    out = net(*inputs)
    assert isinstance(out, NetOutput)
    assert out.assign.shape == (2, N, NC)
    assert out.deform.shape == (2, NC, 3)
    loss = _loss(net, inputs)
    loss.backward()
    assert torch.isfinite(loss)
    for name, p in net.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name


@pytest.mark.slow
@pytest.mark.parametrize("rgb", RGB_BACKBONES)
@pytest.mark.parametrize("point", POINT_BACKBONES)
def test_every_pair_trains_at_paper_size(rgb: str, point: str) -> None:
    # Paper sizes (crop 256, 1024 points and prior points), batch 2: several seconds a pair.
    net = build_model(ModelConfig(rgb=rgb, point=point, variant="paper"))
    g = torch.Generator().manual_seed(0)
    rgb_in = torch.randn(2, 3, 256, 256, generator=g)
    points = torch.randn(2, 1024, 3, generator=g) * 0.1
    choose = torch.randint(0, 256 * 256, (2, 1024), generator=g)
    prior = torch.rand(2, 1024, 3, generator=g) - 0.5
    out = net(rgb_in, points, choose, torch.tensor([0, 3]), prior)
    assert out.assign.shape == (2, 1024, 1024) and out.deform.shape == (2, 1024, 3)
    loss = total_loss(out, prior, torch.rand(2, 1024, 3, generator=g) - 0.5, torch.rand(2, 1024, 3, generator=g))
    loss.total.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())


@pytest.mark.parametrize("rgb,point", [("pixelformer", "pointformer"), ("psp", "mlp")])
def test_every_parameter_gets_a_nonzero_gradient(rgb: str, point: str) -> None:
    # One sample per category, so that every row of the category-specific last layers is used; a
    # 64 crop, because at 32 every attention stage has a single key and its queries get no gradient.
    net = _tiny(rgb, point, s=64)
    _loss(net, _inputs(6, s=64, categories=[0, 1, 2, 3, 4, 5])).backward()
    dead = [name for name, p in net.named_parameters() if not p.grad.abs().sum() > 0]
    assert not dead


@pytest.mark.parametrize("name", RGB_BACKBONES)
@pytest.mark.parametrize("variant", ["paper", "lite"])
def test_rgb_backbones_keep_the_crop_size(name: str, variant: str) -> None:
    net = build_rgb_backbone(name, variant, img_size=64).eval()
    with torch.no_grad():
        for s in (32, 64):
            assert net(torch.randn(1, 3, s, s)).shape == (1, 32, s, s)


def test_lite_backbones_at_96() -> None:
    for name in RGB_BACKBONES:
        net = build_rgb_backbone(name, "lite", img_size=96)
        assert net(torch.randn(2, 3, 96, 96)).shape == (2, 32, 96, 96)


@pytest.mark.parametrize("name", POINT_BACKBONES)
@pytest.mark.parametrize("variant", ["paper", "lite"])
def test_point_backbones_give_64_channels(name: str, variant: str) -> None:
    net = build_point_backbone(name, variant).eval()
    with torch.no_grad():
        assert net(torch.randn(2, N, 3)).shape == (2, N, 64)
        assert net(torch.randn(1, 37, 3)).shape == (1, 37, 64)


@pytest.mark.parametrize("name", ["pointformer", "mlp"])
def test_point_branch_is_permutation_equivariant(name: str) -> None:
    torch.manual_seed(0)
    net = build_point_backbone(name, "paper").eval()
    points = torch.randn(2, N, 3)
    perm = torch.randperm(N)
    with torch.no_grad():
        out = net(points)
        out_perm = net(points[:, perm])
    torch.testing.assert_close(out_perm, out[:, perm], rtol=1e-4, atol=1e-5)


def test_whole_network_is_permutation_equivariant() -> None:
    net = _tiny("pixelformer", "pointformer").eval()
    rgb, points, choose, category, prior = _inputs(2)
    perm = torch.randperm(N, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        out = net(rgb, points, choose, category, prior)
        out_perm = net(rgb, points[:, perm], choose[:, perm], category, prior)
    torch.testing.assert_close(out_perm.assign, out.assign[:, perm], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out_perm.deform, out.deform, rtol=1e-4, atol=1e-6)


def test_fast_paths_equal_the_straightforward_layers() -> None:
    net = _tiny("pixelformer", "pointformer").eval()
    rgb, points, choose, category, prior = _inputs(3)
    with torch.no_grad():
        feats = net.rgb_backbone.encode(rgb)
        dec = net.rgb_backbone.decoder
        torch.testing.assert_close(dec(feats), dec.forward_reference(feats), rtol=1e-4, atol=1e-5)
        pix = net.pixel_features(rgb, choose)
        geo = net.point_backbone(points)
        fast = net.heads(pix, geo, category, prior)
        ref = net.heads.forward_reference(pix, geo, category, prior)
    torch.testing.assert_close(fast.assign, ref.assign, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(fast.deform, ref.deform, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("name", ["pixelformer", "pvt"])
def test_features_at_chosen_pixels_equal_the_gathered_map(name: str) -> None:
    net = build_rgb_backbone(name, "lite", img_size=64).eval()
    rgb = torch.randn(2, 3, 64, 64)
    choose = torch.randint(0, 64 * 64, (2, N), generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        full = net(rgb).flatten(2)  # (B, 32, S*S)
        ref = torch.gather(full, 2, choose[:, None].expand(-1, 32, -1))
        torch.testing.assert_close(net.features_at(rgb, choose), ref, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("shapes", [((8, 8), (64, 64)), ((3, 5), (12, 7)), ((1, 1), (4, 4)), ((16, 16), (5, 9))])
def test_resize_is_interpolate_with_its_gradient(shapes) -> None:
    (h, w), size = shapes
    g = torch.Generator().manual_seed(6)
    x = torch.randn(2, 3, h, w, generator=g, requires_grad=True)
    grad = torch.randn(2, 3, *size, generator=g)
    ref = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    (ref_grad,) = torch.autograd.grad(ref, x, grad)
    out = resize(x, size)
    (out_grad,) = torch.autograd.grad(out, x, grad)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out_grad, ref_grad, rtol=1e-5, atol=1e-5)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert resize(x, size).dtype == torch.bfloat16
    with torch.inference_mode():  # the interpolation matrices kept from here must still serve a graph later
        resize(torch.randn(1, 1, h + 1, w), size)
    assert resize(torch.randn(1, 1, h + 1, w, requires_grad=True), size).requires_grad


def test_upsample_at_equals_interpolate_then_gather() -> None:
    g = torch.Generator().manual_seed(3)
    for h, w, out_h, out_w in ((4, 4, 8, 8), (3, 5, 6, 10), (16, 16, 32, 32)):
        x = torch.randn(2, 3, h, w, generator=g)
        index = torch.randint(0, out_h * out_w, (2, 40), generator=g)
        full = F.interpolate(x, size=(out_h, out_w), mode="bilinear", align_corners=False).flatten(2)
        ref = torch.gather(full, 2, index[:, None].expand(-1, 3, -1))
        torch.testing.assert_close(upsample_at(x, index, (out_h, out_w)), ref)


def test_flushed_softmax_is_softmax_without_subnormals() -> None:
    x = (torch.randn(3, 7, 7, generator=torch.Generator().manual_seed(4)) * 60).requires_grad_()
    a = flushed_softmax(x, dim=-1)
    ref = torch.softmax(x, dim=-1)
    torch.testing.assert_close(a, ref, rtol=1e-5, atol=1e-29)
    g = torch.randn(3, 7, 7, generator=torch.Generator().manual_seed(5))
    (grad,) = torch.autograd.grad(a, x, g)
    (ref_grad,) = torch.autograd.grad(ref, x, g)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-5, atol=1e-29)
    tiny = torch.finfo(torch.float32).tiny
    for t in (a, grad):
        assert not ((t != 0) & (t.abs() < tiny)).any()


def test_instance_norm_matches_torch() -> None:
    torch.manual_seed(0)
    norm = InstanceNorm(5)
    nn.init.normal_(norm.weight)
    nn.init.normal_(norm.bias)
    cases = ((nn.InstanceNorm2d, torch.randn(2, 5, 4, 6)), (nn.InstanceNorm1d, torch.randn(2, 5, 9)))
    for ref_cls, x in cases:
        ref = ref_cls(5, affine=True)
        ref.load_state_dict(norm.state_dict())
        torch.testing.assert_close(norm(x), ref(x))
    assert norm(torch.randn(2, 5, 1, 1)).shape == (2, 5, 1, 1)  # nn.InstanceNorm2d refuses this in training


def test_token_instance_norm_is_instance_norm_over_the_points() -> None:
    torch.manual_seed(0)
    norm = TokenInstanceNorm(5)
    nn.init.normal_(norm.weight)
    nn.init.normal_(norm.bias)
    ref = nn.InstanceNorm1d(5, affine=True)
    ref.load_state_dict(norm.state_dict())
    x = (torch.randn(3, 40, 5) * 3 + 2).requires_grad_()  # (B, N, C)
    out = norm(x)
    torch.testing.assert_close(out, ref(x.transpose(1, 2)).transpose(1, 2), rtol=1e-5, atol=1e-5)
    g = torch.randn(3, 40, 5)
    (grad,) = torch.autograd.grad(out, x, g)
    (ref_grad,) = torch.autograd.grad(ref(x.transpose(1, 2)).transpose(1, 2), x, g)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match=r"\(B, N, 5\)"):
        norm(torch.randn(3, 5, 40))


def test_pointwise_conv_is_the_conv1d_of_the_transpose() -> None:
    torch.manual_seed(0)
    layer = PointwiseConv(6, 4)
    x = torch.randn(2, 9, 6)  # (B, N, C)
    ref = F.conv1d(x.transpose(1, 2), layer.weight, layer.bias).transpose(1, 2)
    torch.testing.assert_close(layer(x), ref, rtol=1e-5, atol=1e-6)
    assert [n for n, _ in layer.named_parameters()] == ["weight", "bias"] and layer.weight.shape == (4, 6, 1)
    with pytest.raises(ValueError, match=r"\(B, N, 6\)"):
        layer(torch.randn(2, 6, 9))


def _assert_same_outputs_and_gradients(module: nn.Module, x, grad: torch.Tensor, rtol: float = 1e-5,
                                       atol: float = 1e-5) -> None:
    """``module(x)`` and ``module.forward_reference(x)``: the same outputs and gradients (of the input, a tensor or
    a list of them, and of the parameters)."""
    inputs = list(x) if isinstance(x, list | tuple) else [x]
    runs = []
    for fn in (module, module.forward_reference):
        out = fn(x)
        runs.append([out.detach(), *torch.autograd.grad(out, [*inputs, *module.parameters()], grad)])
    for fast, ref in zip(*runs, strict=True):
        torch.testing.assert_close(fast, ref, rtol=rtol, atol=atol)


def _ffn(dim: int, hidden: int, seed: int = 0) -> ConvFFN:
    ffn = ConvFFN(dim, hidden)
    init_parameters(ffn, torch.Generator().manual_seed(seed))
    with torch.no_grad():  # biases as large as the weights, so that a wrong border shows
        ffn.fc1.bias.normal_(0.0, 1.0, generator=torch.Generator().manual_seed(seed + 1))
    return ffn


@pytest.mark.parametrize("shape", [(2, 8, 8), (16, 1, 1), (3, 2, 5)])
def test_composed_cffn_is_the_plain_order_with_its_gradients(shape: tuple[int, int, int]) -> None:
    b, h, w = shape
    ffn = _ffn(4, 16)
    assert ffn.composes(b * h * w, reused=False)  # the composed order is what runs below
    g = torch.Generator().manual_seed(3)
    x = torch.randn(b, 4, h, w, generator=g, requires_grad=True)
    grad = torch.randn(b, 4, h, w, generator=g)
    _assert_same_outputs_and_gradients(ffn, x, grad)
    with pytest.raises(ValueError, match=r"\(B, 4, H, W\)"):
        ffn(torch.randn(1, 5, 4, 4))


def test_cffn_keeps_the_composition_only_while_its_parameters_and_map_stay() -> None:
    ffn = _ffn(4, 16).eval()
    g = torch.Generator().manual_seed(4)
    x, y = torch.randn(2, 4, 6, 6, generator=g), torch.randn(1, 4, 3, 7, generator=g)
    with torch.no_grad():
        first = ffn(x)
        kept = ffn._kept._entry[1][0]
        torch.testing.assert_close(ffn(x), first, rtol=0, atol=0)
        assert ffn._kept._entry[1][0] is kept  # reused, not composed again
        torch.testing.assert_close(ffn(y), ffn.forward_reference(y), rtol=1e-5, atol=1e-5)  # another map size
        ffn.conv.weight.mul_(0.5)  # an optimiser step in place
        torch.testing.assert_close(ffn(x), ffn.forward_reference(x), rtol=1e-5, atol=1e-5)
        ffn.load_state_dict(_ffn(4, 16, seed=7).state_dict())
        torch.testing.assert_close(ffn(x), ffn.forward_reference(x), rtol=1e-5, atol=1e-5)
        ffn(x)
        ffn.fc1.weight.data.mul_(2.0)  # bypasses the version counter: forgotten by hand
        forget_compositions(ffn)
        torch.testing.assert_close(ffn(x), ffn.forward_reference(x), rtol=1e-5, atol=1e-5)
    with torch.autocast("cpu", dtype=torch.bfloat16), torch.no_grad():
        fast, ref = ffn(x), ffn.forward_reference(x)
        assert ffn.hidden_map(x).dtype == torch.bfloat16  # the largest map stays bf16, as in the plain order
    assert fast.dtype == ref.dtype == torch.bfloat16
    torch.testing.assert_close(fast.float(), ref.float(), rtol=0.05, atol=0.05)


def test_a_composition_kept_in_inference_mode_serves_a_later_graph() -> None:
    ffn = _ffn(4, 16).eval().requires_grad_(False)  # frozen: the composition is kept with grad mode on too
    x = torch.randn(2, 4, 6, 6, generator=torch.Generator().manual_seed(9))
    with torch.inference_mode():
        ffn(x)
    xg = x.clone().requires_grad_()
    (grad,) = torch.autograd.grad(ffn(xg).sum(), xg)
    xr = x.clone().requires_grad_()
    (ref,) = torch.autograd.grad(ffn.forward_reference(xr).sum(), xr)
    torch.testing.assert_close(grad, ref, rtol=1e-5, atol=1e-5)


def test_ffns_compose_only_where_it_pays() -> None:
    # The paper's last Pixelformer stage at a 256 crop: C 256, hidden 1024, 8 x 8.
    last = ConvFFN(256, 1024)
    assert ConvFFN(32, 256).composes(64 * 64, reused=False)
    assert last.composes(8 * 8, reused=True)  # batch 1 at inference, the composition kept
    assert not last.composes(8 * 8, reused=False)  # batch 1 in training: composing costs more
    assert last.composes(8 * 8 * 8, reused=False)  # batch 8 in training
    assert not ConvFFN(256, 1024, depthwise=True).composes(8 * 8 * 8, reused=True)
    assert PointFFN(256, 1024).composes(8 * 1024, reused=False) and not PointFFN(256, 1024).composes(64, False)


def test_pixel_decoder_is_the_paper_order_with_its_gradients() -> None:
    g = torch.Generator().manual_seed(10)
    dec = PixelMLPDecoder((4, 6, 8, 10), embed_dim=12, up_dims=(5, 7), out_dim=3)
    init_parameters(dec, g)
    with torch.no_grad():
        for act in dec.up_acts:
            act.weight.uniform_(-1.0, 1.0, generator=g)
        for m in dec.modules():
            if isinstance(m, nn.Conv2d):
                m.bias.normal_(0.0, 1.0, generator=g)
    feats = [torch.randn(2, c, 8 >> i, 8 >> i, generator=g, requires_grad=True) for i, c in enumerate((4, 6, 8, 10))]
    grad = torch.randn(2, 3, 32, 32, generator=g)
    _assert_same_outputs_and_gradients(dec, feats, grad, rtol=1e-4)


def test_composed_point_ffn_is_the_three_layers_with_their_gradients() -> None:
    ffn = PointFFN(4, 16)
    init_parameters(ffn, torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(8)
    x = torch.randn(3, 10, 4, generator=g, requires_grad=True)
    grad = torch.randn(3, 10, 4, generator=g)
    assert ffn.composes(30, reused=False)
    _assert_same_outputs_and_gradients(ffn, x, grad)
    with torch.no_grad():
        ffn(x)
        ffn.fc1.bias.add_(1.0)  # changed in place: the kept product must not serve again
        torch.testing.assert_close(ffn(x), ffn.forward_reference(x), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"\(B, N, 4\)"):
        ffn(torch.randn(3, 4, 10))


def test_spatial_reduction_attention_formula() -> None:
    torch.manual_seed(0)
    attn = SpatialReductionAttention(dim=8, heads=2, sr_ratio=2)
    x = torch.randn(1, 8, 4, 4)
    q = attn.q(x).flatten(2)  # (1, 8, 16)
    kv = attn.kv(x).flatten(2)  # (1, 16, 4)
    outs = []
    for h in range(2):
        qh, kh, vh = q[0, 4 * h:4 * h + 4], kv[0, 4 * h:4 * h + 4], kv[0, 8 + 4 * h:8 + 4 * h + 4]
        a = torch.softmax(qh.t() @ kh / 2.0, dim=-1)  # (16, 4), scale 1 / sqrt(4)
        outs.append((a @ vh.t()).t())  # (4, 16)
    ref = attn.proj(torch.cat(outs).view(1, 8, 4, 4))
    torch.testing.assert_close(attn(x), ref, rtol=1e-5, atol=1e-6)


def test_channel_attention_formula() -> None:
    torch.manual_seed(0)
    attn = ChannelWiseAttention(dim=10, heads=5)
    x = torch.randn(2, 10, 7)  # channels-first (B, C, N), the paper's form, with the layers' Conv1d weights
    q, kv = (F.conv1d(x, m.weight) for m in (attn.q, attn.kv))
    k, v = kv[:, :10], kv[:, 10:]
    affinity = torch.softmax(q @ k.transpose(1, 2) * (10 / 5) ** -0.5, dim=-1)  # (B, C, C)
    ref = F.conv1d(affinity @ v, attn.proj.weight)  # (B, C, N)
    torch.testing.assert_close(attn(x.transpose(1, 2)), ref.transpose(1, 2), rtol=1e-5, atol=1e-6)


def test_forward_rejects_bad_inputs() -> None:
    net = _tiny("psp", "mlp")
    rgb, points, choose, category, prior = _inputs(2)
    with pytest.raises(ValueError, match="S divisible by 32"):
        net(torch.randn(2, 3, 40, 40), points, choose, category, prior)
    with pytest.raises(ValueError, match="points"):
        net(rgb, points[..., :2], choose, category, prior)
    with pytest.raises(ValueError, match="choose must index"):
        net(rgb, points, choose + S * S, category, prior)
    with pytest.raises(ValueError, match="category"):
        net(rgb, points, choose, category + 6, prior)
    with pytest.raises(ValueError, match="prior"):
        net(rgb, points, choose, category, prior[:, :10])
    with pytest.raises(ValueError, match="choose"):
        net(rgb, points, choose.int(), category, prior)


def test_center_points_makes_the_outputs_translation_invariant() -> None:
    rgb, points, choose, category, prior = _inputs(2)
    shift = torch.tensor([0.3, -0.2, 0.9])
    centred = build_model(ModelConfig(variant="lite", img_size=S, nv_prior=NC, center_points=True)).eval()
    plain = build_model(ModelConfig(variant="lite", img_size=S, nv_prior=NC)).eval()
    with torch.no_grad():
        a, b = (centred(rgb, p, choose, category, prior) for p in (points, points + shift))
        c, d = (plain(rgb, p, choose, category, prior) for p in (points, points + shift))
    torch.testing.assert_close(a.assign, b.assign, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(a.deform, b.deform, atol=1e-5, rtol=1e-4)
    assert (c.assign - d.assign).abs().max() > 1e-3  # without centring the shift does reach the output
