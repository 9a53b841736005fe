"""Depth refinement of a pose: a search over the heading about the model's up axis, then ICP.

Not part of SPD or 6D-ViT, which recover the pose by Umeyama + RANSAC alone; ``eval.refine`` turns
it on (the CPU configs do, the paper config does not). It runs after the depth scale check
(``pipelines.pose.scale_check``) and keeps that scale.

Why. The network learns a camera's and a mug's up axis early and their heading late: the heading
lies in a small part, the lens or the handle (docs/experiments.md, on camera and mug). Where it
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

Starts. Every heading starts twice: from the estimate's translation, and from it centred on the observed
points (``centred_starts``: moved so that the half of the placed model nearer the camera, along the line of
sight, has the points' centroid; the points are the visible surface). Where the network's NOCS of a box-like
body are collapsed towards its middle, Umeyama's translation lies too near the camera, and ICP from there
finds the wrong heading: for the demo's cameras, from the support's axis with the ground-truth model, 48 %
within 10 degrees against 98 % from the true translation; the centred starts bring the demo's cameras from
17 % to 41 % (docs/experiments.md, "The refinement starts from a centred translation too").

Coarse to fine, in one batch (``refine_poses``). The starts of every instance of a frame are fitted at
once, and a hypothesis stops at its ICP fixed point (its pairs repeat: more steps would give the same fit).
Each start is first fitted to COARSE_POINTS of the observed points, evenly strided through them, for
COARSE_ITERATIONS steps; the KEEP of least cost go on from there with every point for ITERATIONS steps:
faster than fitting every start to every point and about as accurate (its speed and accuracy against the
full search: docs/experiments.md, "The refinement fits a frame's starts in one batch"). ICP after 25 steps
has not always reached its fixed point, so the two searches' refined poses can differ by more than a degree,
in either direction; ``keep`` 0 gives the full search (``heading_hypotheses``, the per-instance reference)
within rounding.

About the support (``ups``, ``eval.refine_support``). An instance that stands on the frame's support plane
(``pipelines.pose.support``) starts from its estimate turned onto the plane's normal, and with ``hold_up`` every
ICP step of those starts turns about that normal alone (``axis_fit``, the closed-form least-squares turn about
an axis) instead of a free rotation: the fitted plane's normal lies within a tenth of a degree of an upright
object's up axis, and ICP left free tilts it towards the reconstruction's errors (a bowl's up axis 3.7 degrees
off, median) and searches the heading about a tilted axis. Held, the demo's bowls reach 5 degrees in 96-100 %
and its cameras 10 degrees and 5 cm in 64-72 % (docs/experiments.md, "ICP about the support's normal"). A
bottle or can on the support (``sides``) also starts from its estimate laid on its side there, every heading
about the normal, and is held about it the same way: the least cost decides whether it stands or lies, and the
headings about the normal turn a lying one end for end, which turns about its own axis never do.

Symmetric categories go through the same search; their heading does not matter, but the 12 starts are
12 tries of ICP, and the least cost among them finds the up axis better than one.

The search's span. ``span_deg`` < 180 keeps only the start headings within that angle of the network's
(``eval.refine_span_deg``, per category; 90: the seven within a quarter turn). The CPU configs give the
laptop 90. An open laptop is nearly symmetric under the half turn that swaps its base and its lid (about the
axis that bisects them): from a start turned by 120-210 degrees ICP converges to the swapped laptop, which
fits the observed points as well as the true one or better, since the reconstruction's lid angle is not
the instance's. The network learns the laptop's heading from its large parts, but not always to within a
quarter turn; the starts within one bring those back (docs/recipes.md, "The depth refinement").

Limits: every observed point is fitted, so a mask that takes in background or a neighbour pulls the
pose towards those points. On the demo's 5-minute detector's masks the refinement does not help
(docs/recipes.md, "The depth refinement").

Conventions: OpenCV camera frame, metres; model in NOCS units; points (N, 3) the observed points the
network saw (its input subset: what the pose was fitted to).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from pipelines.pose.geometry import axis_rotations, pose_errors
from pipelines.pose.scale_check import FrameDepth, seen_through
from pipelines.pose.support import laid_onto, turned_onto
from pipelines.pose.umeyama_ransac import PoseEstimate, rotation_from_covariance, similarity_matrix, umeyama_batched

HEADINGS = 12  # start headings, 30 degrees apart
ITERATIONS = 25
CAP = 0.1  # NOCS units: an observed point farther than this from the model costs this
FREE_WEIGHT = 0.1
MARGIN_M = 0.015
MIN_POINTS = 32
COARSE_POINTS = 64  # observed points every start is first fitted to ...
COARSE_ITERATIONS = 8  # ... for this many ICP steps, ...
KEEP = 3  # ... before the best few of an instance go on with every point
CENTRE = True  # each start's translation centred on the observed points (``centred_starts``)
HOLD_UP = True  # ICP of a start turned onto the support turns about the support's normal only (``axis_fit``)
PAIR_GUARD = 1e-9  # NOCS units: a pair stands only where it wins by more than rounding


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


def centred_starts(R: np.ndarray, t: np.ndarray, s: np.ndarray, models: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """Start translations (H, 3) of H hypotheses: rotations R (H, 3, 3), translations t (H, 3), scales s (H,),
    models (H, Nc, 3) and their observed points' centroids (H, 3). Each t moves so that the half of its placed
    model nearer the camera (along the line of sight to t) has the observed points' centroid: the points
    are the visible surface, not the whole object (module docstring, "Starts")."""
    X = s[:, None, None] * np.einsum("hij,hnj->hni", R, models) + t[:, None]  # (H, Nc, 3) placed models
    view = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)  # (H, 3)
    along = np.einsum("hni,hi->hn", X, view)  # (H, Nc) depth along the line of sight
    front = along <= np.median(along, axis=1, keepdims=True)  # (H, Nc)
    mu = (X * front[..., None]).sum(1) / front.sum(1)[:, None]  # (H, 3)
    return t + centroid - mu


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
                       span_deg: float = 180.0, centre: bool = CENTRE) -> Hypotheses | None:
    """The start rotations of ``est`` (module docstring: ``headings`` about its up axis, those within
    ``span_deg`` of its own), each refined by ICP against the observed ``points`` (N, 3) with the scale kept,
    and their costs (with ``centre``, every heading twice: the estimate's translation, then centred).
    ``model`` (Nc, 3): the reconstructed model. ``trim`` < 1: each ICP step fits only that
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
    if centre:  # every heading from both translations
        t = np.concatenate([t, centred_starts(R, t, np.full(len(R), s), np.broadcast_to(model, (len(R), *model.shape)),
                                              np.broadcast_to(P.mean(0), t.shape))])
        R = np.concatenate([R, R])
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


def full_search_pose(est: PoseEstimate, points: np.ndarray, model: np.ndarray, frame: FrameDepth,
                     **kwargs) -> PoseEstimate:
    """The per-instance reference search: the least-cost hypothesis of ``heading_hypotheses`` (its keyword
    arguments; ties: the first, the network's heading), or ``est`` where there is none."""
    hyp = heading_hypotheses(est, points, model, frame, **kwargs)
    return est if hyp is None else hyp.pose(est, int(np.argmin(hyp.cost)))


def kabsch_weighted(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted rigid fits dst ~ R src + t of H padded point-set pairs: src, dst (H, N, 3), weights w (H, N) (0 for
    padding) -> R (H, 3, 3), t (H, 3); the fit of ``kabsch_batched`` on each pair's weight-1 rows."""
    ws = w.sum(1)[:, None]  # (H, 1)
    mu_s, mu_d = (w[:, None] @ src)[:, 0] / ws, (w[:, None] @ dst)[:, 0] / ws  # (H, 3)
    cov = ((dst - mu_d[:, None]) * w[..., None]).transpose(0, 2, 1) @ (src - mu_s[:, None])  # (H, 3, 3)
    R = rotation_from_covariance(cov)[0]
    return R, mu_d - np.einsum("hij,hj->hi", R, mu_s)


def axis_fit(src: np.ndarray, dst: np.ndarray, w: np.ndarray, R: np.ndarray, axis: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted fits dst ~ A R src + t of H padded point-set pairs where A turns about the unit ``axis`` (H, 3)
    alone: src, dst (H, N, 3), weights w (H, N), the rotations R (H, 3, 3) to turn -> A R (H, 3, 3), t (H, 3).

    With a = R src and b = dst about their weighted means, the turn by theta about u maximises
    sum w (A a) . b = const + cos(theta) sum w a_perp . b + sin(theta) sum w (u x a) . b, so
    theta = atan2(sum w (u x a) . b, sum w a_perp . b)."""
    u = axis / np.linalg.norm(axis, axis=1, keepdims=True)  # (H, 3)
    a = np.einsum("hij,hnj->hni", R, src)  # (H, N, 3)
    ws = w.sum(1)[:, None]  # (H, 1)
    mu_a, mu_b = (w[:, None] @ a)[:, 0] / ws, (w[:, None] @ dst)[:, 0] / ws  # (H, 3)
    a, b = a - mu_a[:, None], dst - mu_b[:, None]
    a_perp = a - np.einsum("hni,hi->hn", a, u)[..., None] * u[:, None]
    cos_part = np.einsum("hn,hni,hni->h", w, a_perp, b)
    sin_part = np.einsum("hn,hni,hni->h", w, np.cross(u[:, None], a), b)
    theta = np.arctan2(sin_part, cos_part)
    c, sn = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    Kx = np.zeros((len(u), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    Kx = Kx - Kx.transpose(0, 2, 1)  # [u]x
    A = c * np.eye(3) + sn * Kx + (1 - c) * np.einsum("hi,hj->hij", u, u)  # (H, 3, 3) Rodrigues
    return A @ R, mu_b - np.einsum("hij,hj->hi", A, mu_a)


class _Batch(NamedTuple):
    """The hypotheses of several instances stacked: instance index (H,), observed points padded (H, N, 3) with
    their weights (H, N), scale (H,), rotation (H, 3, 3), translation (H, 3), and the axis each may turn about
    alone (H, 3) (zeros: any rotation)."""

    inst: np.ndarray
    P: np.ndarray
    w: np.ndarray
    s: np.ndarray
    R: np.ndarray
    t: np.ndarray
    axis: np.ndarray


def _icp(b: _Batch, trees: dict, models: np.ndarray, steps: np.ndarray) -> tuple[_Batch, np.ndarray]:
    """ICP of every hypothesis of ``b``, ``steps`` (H,) steps each, the scale kept; a hypothesis whose pairs repeat
    is at its fixed point and stops there (the same pairs give the same fit). Returns the refined batch and the
    distances (H, N) of its observed points to the placed model, NOCS units (padding: 0).

    A point's pair is looked up again only where it may have changed. A lookup finds the nearest model point and
    the second nearest, at d1 < d2: the pair stands while the point has moved by less than (d2 - d1) / 2 in the
    model frame. Each step bounds every point's move by its hypothesis's change of pose: q = R^T (p - mu) / s +
    R^T (mu - t) / s (mu: the observed points' mean) moves by at most (|R' - R| |p - mu| + |c' - c|) / s, with
    c = R^T (mu - t) and |R' - R| = sqrt(3 - tr(R'^T R)). The steps move the points less and less, and most pairs
    stand: the same pairs as a lookup of every point at every step, with fewer queries."""
    R, t = b.R.copy(), b.t.copy()
    pairs = np.full(b.w.shape, -1)
    going = np.ones(len(R), dtype=bool)
    valid = b.w > 0
    d = np.zeros(b.w.shape)
    mu = (b.w[:, None] @ b.P)[:, 0] / b.w.sum(1)[:, None]  # (H, 3)
    reach = np.sqrt(((b.P - mu[:, None]) ** 2).sum(-1)) * (1 + PAIR_GUARD)  # (H, N) |p - mu|, rounded up
    J = np.zeros(b.w.shape, dtype=np.int64)  # each point's pair, and by how much more it may move: ...
    slack = np.full(b.w.shape, -1.0)  # ... (d2 - d1) / 2 at its lookup, less the moves since (< 0: look up)
    last_R, last_c = R.copy(), np.zeros(t.shape)
    for step in range(int(steps.max(initial=0)) + 1):
        h = np.nonzero(going)[0]
        if not len(h):
            break
        rows = slice(None) if len(h) == len(R) else h  # views while every hypothesis goes on
        q = (b.P[rows] - t[rows, None]) @ R[rows] / b.s[rows, None, None]  # (h, N, 3) model frame: R^T (p - t) / s
        c = np.einsum("hji,hj->hi", R[rows], mu[rows] - t[rows])  # (h, 3) R^T (mu - t)
        if step:
            turn = np.sqrt(np.maximum(3.0 - np.einsum("hij,hij->h", R[rows], last_R[rows]), 0.0))
            shift = np.sqrt(((c - last_c[rows]) ** 2).sum(-1))
            move = (turn[:, None] * reach[rows] + shift[:, None] * (1 + PAIR_GUARD) + PAIR_GUARD) / b.s[rows, None]
            slack[rows] -= move
        last_R[rows], last_c[rows] = R[rows], c
        J_h, slack_h = J[rows], slack[rows]
        hl, nl = np.nonzero(valid[rows] & (slack_h < 0))
        owner = b.inst[h[hl]]
        for i in np.unique(owner):  # one KD-tree a model
            k = owner == i
            dd, jj = trees[i].query(q[hl[k], nl[k]], k=2)
            J_h[hl[k], nl[k]], slack_h[hl[k], nl[k]] = jj[:, 0], (dd[:, 1] - dd[:, 0]) / 2 - PAIR_GUARD
        if len(hl) and not isinstance(rows, slice):  # copies: back into the batch's arrays
            J[h], slack[h] = J_h, slack_h
        done = (J_h == pairs[h]).all(1) | (steps[h] <= step)
        pairs[h] = J_h
        going[h[done]] = False
        paired = models[b.inst[h, None], J_h]  # (h, N, 3) each point's model point
        if done.any():
            d[h[done]] = np.sqrt(((q[done] - paired[done]) ** 2).sum(-1)) * valid[h[done]]
        fit = ~done
        if fit.any():
            held = (b.axis[h] != 0).any(1)
            free, hold = h[fit & ~held], h[fit & held]
            if len(free):
                R[free], t[free] = kabsch_weighted(b.s[free, None, None] * paired[fit & ~held], b.P[free], b.w[free])
            if len(hold):
                R[hold], t[hold] = axis_fit(b.s[hold, None, None] * paired[fit & held], b.P[hold], b.w[hold],
                                            R[hold], b.axis[hold])
    return b._replace(R=R, t=t), d


def refine_poses(ests: list[PoseEstimate], points: list[np.ndarray], models: np.ndarray, frame: FrameDepth,
                 spans: list[float] | None = None, headings: int = HEADINGS, iterations: int = ITERATIONS,
                 free_weight: float = FREE_WEIGHT, margin: float = MARGIN_M, cap: float = CAP,
                 coarse_points: int = COARSE_POINTS, coarse_iterations: int = COARSE_ITERATIONS,
                 keep: int = KEEP, ups: list[np.ndarray | None] | None = None,
                 centre: bool = CENTRE, hold_up: bool = HOLD_UP,
                 sides: list[np.ndarray | None] | None = None) -> list[PoseEstimate]:
    """The refined poses of the instances of one frame, fitted as one batch (module docstring): estimates (I,),
    their observed points (I of (N_i, 3)), reconstructed models (I, Nc, 3), each instance's search span in
    degrees (``spans``; None: 180). Failed estimates and those with fewer than MIN_POINTS distinct finite points
    come back as they are; scale and size are kept. ``ups``: per instance None or an up axis (3,) in the camera
    frame (its support's normal, ``pipelines.pose.support``): the instance's starts then turn about that axis,
    from the estimate turned onto it, in place of the estimate's own, and with ``hold_up`` ICP turns them about
    that axis alone (``axis_fit``: the model's y axis stays on the support's normal). ``sides``: likewise per
    instance None or the support's normal, about which the instance also starts from its estimate laid on its
    side (``support.laid_onto``: a bottle or can lying on the table), after the ``ups`` starts where it has
    both; ICP turns those about the normal alone too. ``centre``: each heading
    starts twice, from the estimate's translation and from it centred (module docstring, "Starts").

    Coarse to fine: an instance with more than ``keep`` starts fits every start to ``coarse_points`` of its
    observed points (evenly strided through them) for ``coarse_iterations`` steps; the ``keep`` of least cost
    go on from there to the fit of every point for ``iterations`` steps. ``keep`` 0 fits every start to every
    point for ``iterations`` steps (``heading_hypotheses``' search, within rounding). The least final cost
    wins, ties to the first start (the network's heading)."""
    models = np.asarray(models, dtype=np.float64)
    if models.ndim != 3 or models.shape[2] != 3 or models.shape[1] < 3 or len(models) != len(ests) \
            or len(points) != len(ests):
        raise ValueError(f"refine: expected I estimates, I point sets and models (I, Nc, 3) with Nc >= 3, got "
                         f"{len(ests)}, {len(points)} and {models.shape}")
    if headings < 1 or iterations < 0 or keep < 0 or (keep and not (coarse_points >= 3 and
                                                                      0 <= coarse_iterations <= iterations)):
        raise ValueError(f"refine: expected headings >= 1, iterations >= 0, keep >= 0 and, with keep, "
                         f"coarse_points >= 3 and 0 <= coarse_iterations <= iterations; got {headings}, {iterations}, "
                         f"{keep}, {coarse_points} and {coarse_iterations}")
    spans = [180.0] * len(ests) if spans is None else [float(x) for x in spans]
    for name, given in (("an up", ups), ("a side", sides)):
        if given is not None and len(given) != len(ests):
            raise ValueError(f"refine: expected {name} axis or None for each of the {len(ests)} instances, got "
                             f"{len(given)}")
    if len(spans) != len(ests) or not all(0 <= x <= 180 for x in spans):
        raise ValueError(f"refine: expected a span in [0, 180] degrees for each of the {len(ests)} instances, "
                         f"got {spans}")
    turn = (np.arange(headings) * 360.0 / headings + 180.0) % 360.0 - 180.0  # (H,) degrees in [-180, 180)
    rows, sets = [], []  # (instance, estimate, starts (h, 3, 3)); its distinct points in input order
    axes = np.zeros((len(ests), 3))  # per instance the axis its ICP turns about alone (zeros: none)
    for i, (est, pts) in enumerate(zip(ests, points)):
        pts = np.asarray(pts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"refine: expected points (N, 3) of instance {i}, got shape {pts.shape}")
        if not est.ok:
            continue
        pts = pts[np.isfinite(pts).all(1)]
        first = np.sort(np.unique(pts, axis=0, return_index=True)[1]) if len(pts) else np.zeros(0, np.int64)
        if len(first) < MIN_POINTS:
            continue
        R0 = est.sRT[:3, :3] / est.scale
        within = np.abs(turn) <= spans[i] + 1e-9
        turns = y_rotations(headings)[within]  # (h, 3, 3) about the model's own y
        starts = R0[None] @ turns
        up = ups[i] if ups is not None else None
        side = sides[i] if sides is not None else None
        if up is not None or side is not None:  # the support's normal in place of the network's up axis
            n = np.asarray(up if up is not None else side, np.float64)
            n = n / np.linalg.norm(n)
            parts = [turned_onto(R0, n)[None] @ turns] if up is not None else []  # about the model's y, = n
            if side is not None:
                parts.append(axis_rotations(n, np.radians(turn[within])) @ laid_onto(R0, n))  # (h, 3, 3)
            starts = np.concatenate(parts)
            if hold_up:
                axes[i] = n
        rows.append((i, est, starts))
        sets.append(pts[first])
    if not rows:
        return list(ests)
    trees = {i: cKDTree(models[i]) for i, _, _ in rows}
    if centre:  # every heading from both translations: the estimate's, then centred (``centred_starts``)
        rows = [(i, est, np.concatenate([st, st])) for i, est, st in rows]
    n_h = np.array([len(st) for _, _, st in rows])
    owner = np.repeat(np.arange(len(rows)), n_h)  # hypothesis -> row
    inst = np.array([i for i, _, _ in rows])[owner]
    s = np.array([est.scale for _, est, _ in rows])[owner]
    R = np.concatenate([st for _, _, st in rows])
    t = np.concatenate([np.repeat(est.sRT[None, :3, 3], len(st), 0) for _, est, st in rows])
    if centre:
        half = np.concatenate([np.arange(len(st)) >= len(st) // 2 for _, _, st in rows])  # (H,) the second copy
        t[half] = centred_starts(R[half], t[half], s[half], models[inst[half]],
                                 np.stack([p.mean(0) for p in sets])[owner[half]])

    def padded(owner: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each hypothesis's ``counts[row]`` observed points, evenly strided (the input subset lies in raster
        order, so a stride covers the mask), padded: (H, N, 3) and weights (H, N)."""
        width = int(counts[owner].max())
        P, w = np.zeros((len(sets), width, 3)), np.zeros((len(sets), width))  # per row, then per hypothesis
        for r in np.unique(owner):
            pick = np.linspace(0, len(sets[r]) - 1, counts[r]).round().astype(np.int64)
            P[r, : counts[r]], w[r, : counts[r]] = sets[r][pick], 1.0
        return P[owner], w[owner]

    def costs(b: _Batch, d: np.ndarray) -> np.ndarray:
        X = b.s[:, None, None] * np.einsum("hij,hnj->hni", b.R, models[b.inst]) + b.t[:, None]  # (H, Nc, 3)
        return (np.minimum(d, cap) * b.w).sum(1) / b.w.sum(1) + free_weight * seen_through(X, frame, margin)

    full = np.array([len(x) for x in sets])
    steps = np.full(len(owner), iterations)
    coarse = (n_h > keep)[owner] if keep else np.zeros(len(owner), dtype=bool)
    if coarse.any():  # every start on a subset, then the best few on every point
        c = np.nonzero(coarse)[0]
        P, w = padded(owner[c], np.minimum(full, coarse_points))
        b, d = _icp(_Batch(inst[c], P, w, s[c], R[c], t[c], axes[inst[c]]), trees, models,
                    np.full(len(c), coarse_iterations))
        R[c], t[c] = b.R, b.t
        cost = np.full(len(owner), np.inf)
        cost[c] = costs(b, d)
        order = np.lexsort((np.arange(len(owner)), cost, owner))  # each row's least cost first, ties to the first
        rank = np.empty(len(owner), dtype=np.int64)
        rank[order] = np.arange(len(owner)) - np.repeat(np.cumsum(n_h) - n_h, n_h)
        sel = ~coarse | (rank < keep)
        owner, inst, s, R, t, steps = owner[sel], inst[sel], s[sel], R[sel], t[sel], steps[sel]
    P, w = padded(owner, full)
    b, d = _icp(_Batch(inst, P, w, s, R, t, axes[inst]), trees, models, steps)
    cost = costs(b, d)
    out = list(ests)
    for r, (i, est, _) in enumerate(rows):
        hs = np.nonzero(owner == r)[0]
        best = hs[int(np.argmin(cost[hs]))]
        out[i] = PoseEstimate(similarity_matrix(est.scale, b.R[best], b.t[best]), est.scale, est.size, True)
    return out


def refine_pose(est: PoseEstimate, points: np.ndarray, model: np.ndarray, frame: FrameDepth,
                span_deg: float = 180.0, **kwargs) -> PoseEstimate:
    """``est`` with its rotation and translation refined against the observed ``points`` (N, 3) and the frame's
    depth: ``refine_poses`` of this one instance (its keyword arguments), the scale and size kept. A failed
    estimate, or one with too few points, is returned as it is."""
    model = np.asarray(model, dtype=np.float64)
    if model.ndim != 2 or model.shape[1] != 3 or len(model) < 3:
        raise ValueError(f"refine: expected model (Nc, 3) with Nc >= 3, got shape {model.shape}")
    return refine_poses([est], [points], model[None], frame, [span_deg], **kwargs)[0]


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
