"""Each loss against a direct, loop-based evaluation of its formula; weights and the total."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from model.losses import (
    LossWeights,
    chamfer_distance,
    correspondence_loss,
    deformation_loss,
    entropy_loss,
    total_loss,
)
from model.outputs import NetOutput, nocs_estimate, reconstructed_model

pytestmark = pytest.mark.usefixtures("one_thread")


def _rand(*shape: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) - 0.5


def _loop_chamfer(p: torch.Tensor, q: torch.Tensor) -> float:
    total = 0.0
    for b in range(p.shape[0]):
        d = [[sum((float(p[b, i, c]) - float(q[b, j, c])) ** 2 for c in range(3)) for j in range(q.shape[1])]
             for i in range(p.shape[1])]
        total += sum(min(row) for row in d) / p.shape[1]
        total += sum(min(d[i][j] for i in range(p.shape[1])) for j in range(q.shape[1])) / q.shape[1]
    return total / p.shape[0]


def test_chamfer_matches_loops() -> None:
    p, q = _rand(2, 13, 3, seed=1), _rand(2, 9, 3, seed=2)
    assert chamfer_distance(p, q).item() == pytest.approx(_loop_chamfer(p, q), rel=1e-9)
    for chunk in (1, 4, 100):
        assert chamfer_distance(p, q, chunk=chunk).item() == pytest.approx(_loop_chamfer(p, q), rel=1e-9)
    assert chamfer_distance(p, p).item() == pytest.approx(0.0, abs=1e-12)


def test_chamfer_gradient_equals_the_dense_formula() -> None:
    p = _rand(2, 11, 3, seed=3).requires_grad_()
    q = _rand(2, 7, 3, seed=4).requires_grad_()
    chamfer_distance(p, q, chunk=3).backward()
    gp, gq = p.grad.clone(), q.grad.clone()
    p.grad = q.grad = None
    d = ((p[:, :, None] - q[:, None]) ** 2).sum(-1)  # (B, N, M)
    (d.min(2).values.mean() + d.min(1).values.mean()).backward()
    torch.testing.assert_close(gp, p.grad)
    torch.testing.assert_close(gq, q.grad)


def test_chamfer_1024_points_in_small_chunks() -> None:
    p, q = torch.rand(2, 1024, 3), torch.rand(2, 1024, 3)
    d = torch.cdist(p, q) ** 2
    ref = d.min(2).values.mean() + d.min(1).values.mean()
    torch.testing.assert_close(chamfer_distance(p, q, chunk=128), ref, rtol=1e-4, atol=1e-7)


def test_correspondence_matches_loops() -> None:
    pred, gt = _rand(2, 20, 3, seed=5) * 0.5, _rand(2, 20, 3, seed=6) * 0.5  # both branches occur
    total = 0.0
    for b in range(2):
        for i in range(20):
            for c in range(3):
                d = abs(float(pred[b, i, c]) - float(gt[b, i, c]))
                total += d - 0.05 if d > 0.1 else 5 * d * d
    assert correspondence_loss(pred, gt).item() == pytest.approx(total / 40, rel=1e-9)


def test_correspondence_is_continuous_at_the_threshold() -> None:
    gt = torch.zeros(1, 2, 3, dtype=torch.float64)
    below = correspondence_loss(gt + 0.1, gt).item()
    above = correspondence_loss(gt + 0.1 + 1e-9, gt).item()
    assert below == pytest.approx(3 * 5 * 0.01) and above == pytest.approx(below, abs=1e-7)


def test_deformation_matches_loops_and_has_a_finite_gradient_at_zero() -> None:
    d = _rand(3, 10, 3, seed=7)
    norms = [math.sqrt(sum(float(d[b, i, c]) ** 2 for c in range(3))) for b in range(3) for i in range(10)]
    ref = sum(norms) / 30
    assert deformation_loss(d).item() == pytest.approx(ref, rel=1e-9)
    z = torch.zeros(1, 4, 3, requires_grad=True)
    deformation_loss(z).backward()
    assert torch.isfinite(z.grad).all()


def test_entropy_matches_loops() -> None:
    a = _rand(2, 5, 7, seed=8) * 20  # peaked rows: log(softmax) would lose precision, log_softmax does not
    total = 0.0
    for b in range(2):
        for i in range(5):
            row = [math.exp(float(v)) for v in a[b, i]]
            z = sum(row)
            total += -sum(r / z * math.log(r / z) for r in row)
    assert entropy_loss(a).item() == pytest.approx(total / 10, rel=1e-9)
    assert entropy_loss(torch.zeros(1, 3, 8)).item() == pytest.approx(math.log(8))


def test_nocs_estimate_and_reconstruction() -> None:
    a, d, prior = _rand(2, 4, 6, seed=9), _rand(2, 6, 3, seed=10), _rand(2, 6, 3, seed=11)
    out = NetOutput(a, d)
    model = reconstructed_model(out, prior)
    torch.testing.assert_close(model, prior + d)
    nocs = nocs_estimate(out, prior)
    for b in range(2):
        for i in range(4):
            w = torch.softmax(a[b, i], 0)
            ref = sum(w[j] * (prior[b, j] + d[b, j]) for j in range(6))
            torch.testing.assert_close(nocs[b, i], ref)
    with pytest.raises(ValueError, match="prior"):
        nocs_estimate(out, prior[:, :5])


def test_total_is_the_weighted_sum() -> None:
    a, d, prior = _rand(2, 8, 10, seed=12), _rand(2, 10, 3, seed=13) * 0.1, _rand(2, 10, 3, seed=14)
    model_gt, nocs_gt = _rand(2, 12, 3, seed=15), _rand(2, 8, 3, seed=16)
    out = NetOutput(a, d)
    w = LossWeights(cd=2.0, cor=3.0, deform=0.5, spar=0.1)
    terms = total_loss(out, prior, model_gt, nocs_gt, w)
    torch.testing.assert_close(terms.cd, chamfer_distance(prior + d, model_gt))
    torch.testing.assert_close(terms.cor, correspondence_loss(nocs_estimate(out, prior), nocs_gt))
    torch.testing.assert_close(terms.deform, deformation_loss(d))
    torch.testing.assert_close(terms.spar, entropy_loss(a))
    expected = 2 * terms.cd + 3 * terms.cor + 0.5 * terms.deform + 0.1 * terms.spar
    torch.testing.assert_close(terms.total, expected)


def test_weights_default_to_the_paper_and_reach_spd() -> None:
    assert LossWeights() == LossWeights(cd=5.0, cor=1.0, deform=1.0, spar=1e-4)
    assert LossWeights.spd() == LossWeights(deform=0.01)
    assert dataclasses.is_dataclass(LossWeights) and LossWeights.__dataclass_params__.frozen
    with pytest.raises(ValueError, match="non-negative"):
        LossWeights(cd=-1.0)


def test_losses_reject_bad_shapes() -> None:
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        chamfer_distance(torch.zeros(2, 5, 2), torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="nocs_gt"):
        correspondence_loss(torch.zeros(2, 5, 3), torch.zeros(2, 4, 3))
    with pytest.raises(ValueError, match=r"\(B, N, Nc\)"):
        entropy_loss(torch.zeros(5, 3))


def test_assignment_cross_entropy_matches_loops() -> None:
    from model.losses import assignment_cross_entropy

    logits, model, nocs_gt = _rand(2, 7, 5, seed=3), _rand(2, 5, 3, seed=4), _rand(2, 7, 3, seed=5)
    log_p = torch.log_softmax(logits, -1)
    total = 0.0
    for b in range(2):
        for i in range(7):
            d = [sum((float(nocs_gt[b, i, c]) - float(model[b, j, c])) ** 2 for c in range(3)) for j in range(5)]
            total -= float(log_p[b, i, d.index(min(d))])
    assert assignment_cross_entropy(log_p, model, nocs_gt).item() == pytest.approx(total / 14, rel=1e-9)
    with pytest.raises(ValueError, match=r"model \(B, Nc, 3\)"):
        assignment_cross_entropy(log_p, model[:, :4], nocs_gt)
    out = NetOutput(logits, torch.zeros(2, 5, 3, dtype=torch.float64))
    terms = total_loss(out, model, model, nocs_gt, LossWeights(cd=0, cor=0, deform=0, spar=0, ce=2.0))
    torch.testing.assert_close(terms.total, 2 * terms.ce)
