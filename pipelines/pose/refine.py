"""Depth refinement of a pose: a search over the heading about the model's up axis, then ICP.

Not part of SPD or 6D-ViT, which recover the pose by Umeyama + RANSAC alone; ``eval.refine`` turns
it on (the CPU configs do, the paper config does not). It runs after the depth scale check
(``pipelines.pose.scale_check``) and keeps that scale.

Why. The network learns a camera's and a mug's up axis early and their heading late: the heading
lies in a small part, the lens or the handle (BENCHMARKS.md, "Where camera and mug fail"). Where it
does not know the heading, its NOCS estimate of the observed points is averaged over headings, and
Umeyama's rotation is off by tens of degrees about the up axis and tilted with it. The observed
points themselves show the handle or the lens: a rigid fit of the reconstructed model (prior +
deformation) to them finds where the part is, given a start near the right heading.

What. H start rotations R_h = R Ry(2 pi h / H), h = 0 .. H-1 (R Umeyama's; rotations of the placed
model about its own y axis through its centre, the NOCS origin, so t is kept). Each is refined by
ICP with the scale s kept: every observed point is paired with its nearest reconstructed-model point
(one KD-tree in the model frame answers all hypotheses), and R, t are re-fit to the pairs (Kabsch),
ITERATIONS times. No pair is trimmed: the observed points farthest from the model are the handle's
and the lens's, the very points that tell the heading. Each refined hypothesis costs

    cost = mean(min(d, CAP)) + FREE_WEIGHT * seen_through

- d: each observed point's distance to the placed model, in NOCS units (metres / s);
- seen_through: of the placed model's points that project onto a pixel with depth, the fraction
  whose observed depth lies more than MARGIN_M behind them (the camera sees through the model there:
  a lens placed where there is none), as in the scale check but with a tighter margin, since here
  the rotation is what is judged. Its weight is small: the reconstruction's handle is not the
  instance's, and a heavier weight prefers headings that hide the handle behind the body (measured
  in BENCHMARKS.md, with the other constants).

The hypothesis of least cost wins, ties to the smaller h (the network's own heading is h = 0).
Symmetric categories go through the same search; their heading does not matter, but the 12 starts are
12 tries of ICP, and the least cost among them finds the up axis better than one.

The search's span. ``span_deg`` < 180 keeps only the start headings within that angle of the network's
(``eval.refine_span_deg``, per category; 90: the seven within a quarter turn). The CPU configs give the
laptop 90. An open laptop is nearly symmetric under the half turn that swaps its base and its lid (about the
axis that bisects them): from a start turned by 120-210 degrees ICP converges to the swapped laptop, which
fits the observed points as well as the true one or better, since the reconstruction's lid angle is not
the instance's. The network learns the laptop's heading from its large parts, but not always to within a
quarter turn; the starts within one bring those back (BENCHMARKS.md, "The depth refinement").

Limits: every observed point is fitted, so a mask that takes in background or a neighbour pulls the
pose towards those points. On the demo's 5-minute detector's masks the refinement does not help
(BENCHMARKS.md, "The depth refinement").

Conventions: OpenCV camera frame, metres; model in NOCS units; points (N, 3) the observed points the
network saw (its input subset: what the pose was fitted to).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from pipelines.evaluation.metrics import pose_errors
from pipelines.pose.scale_check import FrameDepth, seen_through
from pipelines.pose.umeyama_ransac import PoseEstimate, similarity_matrix, umeyama_batched

HEADINGS = 12  # start headings, 30 degrees apart
ITERATIONS = 25
CAP = 0.1  # NOCS units: an observed point farther than this from the model costs this
FREE_WEIGHT = 0.1
MARGIN_M = 0.015
MIN_POINTS = 32
TURNED_DEG = 15.0  # the predictions' summary and the report count the poses turned by more than this


def y_rotations(n: int) -> np.ndarray:
    """(n, 3, 3) rotations about y by 2 pi h / n, h = 0 .. n-1."""
    a = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((n, 3, 3))
    out[:, 0, 0], out[:, 0, 2], out[:, 1, 1], out[:, 2, 0], out[:, 2, 2] = c, s, 1.0, -s, c
    return out


def kabsch_batched(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid fits dst ~ R src + t of H point-set pairs: (H, N, 3), (H, N, 3) -> R (H, 3, 3), t (H, 3).

    Umeyama's rotation does not depend on the scale, so it is the rigid fit's; t follows with scale 1."""
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if src.ndim != 3 or src.shape[-1] != 3 or src.shape != dst.shape:
        raise ValueError(f"kabsch: expected src and dst (H, N, 3) of one shape, got {src.shape} and {dst.shape}")
    _, R, _ = umeyama_batched(src, dst)
    return R, dst.mean(1) - np.einsum("hij,hj->hi", R, src.mean(1))


class Hypotheses(NamedTuple):
    """The refined start headings of one pose: rotations R (H, 3, 3), translations t (H, 3), costs (H,).
    Row 0 started from the network's own heading."""

    R: np.ndarray
    t: np.ndarray
    cost: np.ndarray

    def pose(self, est: PoseEstimate, h: int) -> PoseEstimate:
        """``est`` with hypothesis ``h``'s rotation and translation; its scale and size kept."""
        return PoseEstimate(similarity_matrix(est.scale, self.R[h], self.t[h]), est.scale, est.size, True)


def heading_hypotheses(est: PoseEstimate, points: np.ndarray, model: np.ndarray, frame: FrameDepth,
                       headings: int = HEADINGS, iterations: int = ITERATIONS, free_weight: float = FREE_WEIGHT,
                       margin: float = MARGIN_M, cap: float = CAP, trim: float = 1.0,
                       span_deg: float = 180.0) -> Hypotheses | None:
    """The start rotations of ``est`` (module docstring: ``headings`` about its up axis, those within
    ``span_deg`` of its own), each refined by ICP against the observed ``points`` (N, 3) with the scale kept,
    and their costs. ``model`` (Nc, 3): the reconstructed model. ``trim`` < 1: each ICP step fits only that
    fraction of the pairs, the nearest (measured worse, kept for the benchmark). None for a failed estimate or
    fewer than MIN_POINTS distinct finite points."""
    points = np.asarray(points, dtype=np.float64)
    model = np.asarray(model, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"refine: expected points (N, 3), got shape {points.shape}")
    if model.ndim != 2 or model.shape[1] != 3 or len(model) < 3:
        raise ValueError(f"refine: expected model (Nc, 3) with Nc >= 3, got shape {model.shape}")
    if headings < 1 or iterations < 0 or not 0 < trim <= 1 or not 0 <= span_deg <= 180:
        raise ValueError(f"refine: expected headings >= 1, iterations >= 0, 0 < trim <= 1 and 0 <= span_deg <= 180, "
                         f"got {headings}, {iterations}, {trim} and {span_deg}")
    if not est.ok:
        return None
    P = np.unique(points[np.isfinite(points).all(1)], axis=0)  # the input subset repeats points
    if len(P) < MIN_POINTS:
        return None
    s = est.scale
    R0, t0 = est.sRT[:3, :3] / s, est.sRT[:3, 3]
    turn = (np.arange(headings) * 360.0 / headings + 180.0) % 360.0 - 180.0  # (H,) degrees in [-180, 180)
    starts = y_rotations(headings)[np.abs(turn) <= span_deg + 1e-9]  # row 0 is the network's heading
    R = R0[None] @ starts  # (H, 3, 3)
    t = np.repeat(t0[None], len(R), 0)  # (H, 3)
    tree = cKDTree(model)
    for step in range(iterations + 1):
        q = np.einsum("hnj,hji->hni", P[None] - t[:, None], R) / s  # (H, N, 3) model frame: R^T (p - t) / s
        d, j = tree.query(q.reshape(-1, 3))
        d, j = d.reshape(len(R), -1), j.reshape(len(R), -1)  # (H, N) NOCS units, model indices
        if step < iterations:
            src, dst = s * model[j], np.broadcast_to(P, q.shape)  # (H, N, 3)
            if trim < 1:
                near = np.argsort(d, axis=1)[:, : max(3, int(np.ceil(trim * len(P))))]  # (H, n)
                src, dst = np.take_along_axis(src, near[..., None], 1), np.take_along_axis(dst, near[..., None], 1)
            R, t = kabsch_batched(src, dst)
    X = s * np.einsum("hij,nj->hni", R, model) + t[:, None]  # (H, Nc, 3)
    return Hypotheses(R, t, np.minimum(d, cap).mean(1) + free_weight * seen_through(X, frame, margin))


def refine_pose(est: PoseEstimate, points: np.ndarray, model: np.ndarray, frame: FrameDepth,
                **kwargs) -> PoseEstimate:
    """``est`` with its rotation and translation refined against the observed ``points`` (N, 3) and the
    frame's depth: the least-cost hypothesis of ``heading_hypotheses``, whose keyword arguments it takes (ties:
    the first, the network's heading); its scale and size are kept. A failed estimate, or one with too few
    points, is returned as it is."""
    hyp = heading_hypotheses(est, points, model, frame, **kwargs)
    return est if hyp is None else hyp.pose(est, int(np.argmin(hyp.cost)))


def rotation_change(before: PoseEstimate, after: PoseEstimate, symmetric: bool = False,
                    folds: int | None = None) -> float:
    """Degrees between the two estimates' rotations, or between their y axes for a ``symmetric`` category,
    whose turn about y means nothing; ``folds`` (``metrics.symmetry_folds``: 1 none, 0 continuous, N N-fold)
    instead of ``symmetric`` takes an N-fold category's turns by 2 pi / N as none (``metrics.pose_errors``;
    0 where either failed)."""
    if not (before.ok and after.ok):
        return 0.0
    sym = np.array([symmetric]) if folds is None else np.array([int(folds)])
    return float(pose_errors(before.sRT[None], after.sRT[None], sym)[0, 0])
