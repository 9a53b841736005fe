"""Determinism under a seed, and a few optimisation steps on one fixed sample."""

from __future__ import annotations

import pytest
import torch

from model.losses import total_loss
from model.registry import ModelConfig, build_model

S, N, NC = 32, 64, 64


pytestmark = pytest.mark.usefixtures("one_thread")


def _sample(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    # A smooth crop and a point cloud whose NOCS is a fixed affine map of it: a learnable sample.
    rgb = torch.nn.functional.interpolate(torch.rand(2, 3, 8, 8, generator=g), size=(S, S), mode="bilinear")
    points = torch.rand(2, N, 3, generator=g) - 0.5
    choose = torch.randint(0, S * S, (2, N), generator=g)
    category = torch.tensor([1, 4])
    prior = torch.rand(2, NC, 3, generator=g) - 0.5
    nocs_gt = 0.8 * points + 0.05
    model_gt = prior * 0.9
    return (rgb, points, choose, category, prior), model_gt, nocs_gt


def _cfg(rgb: str = "pixelformer", point: str = "pointformer") -> ModelConfig:
    return ModelConfig(rgb=rgb, point=point, variant="lite", img_size=S, nv_prior=NC)


def test_same_seed_same_network_and_outputs() -> None:
    a, b, c = build_model(_cfg(), seed=7), build_model(_cfg(), seed=7), build_model(_cfg(), seed=8)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    inputs, _, _ = _sample()
    out_a, out_b = a(*inputs), b(*inputs)
    assert torch.equal(out_a.assign, out_b.assign) and torch.equal(out_a.deform, out_b.deform)


@pytest.mark.parametrize("rgb,point", [("pixelformer", "pointformer"), ("psp", "mlp")])
def test_a_few_steps_on_one_sample_reduce_the_loss(rgb: str, point: str) -> None:
    torch.manual_seed(0)  # PSP's dropout draws from the global generator
    net = build_model(_cfg(rgb, point), seed=0)
    inputs, model_gt, nocs_gt = _sample()
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    losses = []
    for _ in range(30):
        terms = total_loss(net(*inputs), inputs[4], model_gt, nocs_gt)
        opt.zero_grad()
        terms.total.backward()
        opt.step()
        losses.append(terms.total.item())
    assert all(torch.isfinite(torch.tensor(losses)))
    assert min(losses[-5:]) < 0.7 * losses[0], losses


def test_bf16_autocast_step_keeps_fp32_weights_and_learns() -> None:
    """train.precision bf16: the forward under autocast, the losses and weights in fp32, close to the fp32 loss."""
    from model.config import LossWeights
    from pipelines.training.loop import _forward_losses

    net = build_model(_cfg(), seed=3)
    inputs, model_gt, nocs_gt = _sample()
    batch = dict(zip(("rgb", "points", "choose", "cat_id", "prior"), inputs), model=model_gt, nocs=nocs_gt)
    cpu = torch.device("cpu")
    fp32 = _forward_losses(net, batch, LossWeights(), cpu)
    bf16 = _forward_losses(net, batch, LossWeights(), cpu, torch.bfloat16)
    assert bf16.total.dtype == torch.float32 and torch.isfinite(bf16.total)
    assert abs(bf16.total.item() - fp32.total.item()) < 0.05 * fp32.total.item()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    first = None
    for _ in range(8):
        terms = _forward_losses(net, batch, LossWeights(), cpu, torch.bfloat16)
        first = terms.total.item() if first is None else first
        opt.zero_grad()
        terms.total.backward()
        assert all(p.grad is None or torch.isfinite(p.grad).all() for p in net.parameters())
        opt.step()
    assert all(p.dtype == torch.float32 for p in net.parameters())
    assert terms.total.item() < first
