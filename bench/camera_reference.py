"""What SPD's camera mean shape is, measured: a small camera plus a halo, not a unit-diagonal one.

    .venv/bin/python bench/camera_reference.py

The realism target of the priors (Chamfer < 2.0e-3 to SPD's mean of the same category) is met by
five categories and missed by the camera. This script measures why, with the simplest camera
there is, a solid: a box body (depth D along x, height H along y, width W along z) with a lens
cylinder (radius r, length L) on its +x face, 2048 points sampled over its surface.

1. Fit the solid's eight numbers (W, H, D, r, L, the lens centre's y and z, the body's front x)
   to the reference camera by Nelder-Mead on the Chamfer distance, once free and once with the
   solid rescaled to a fixed box diagonal (0.75 ... 1.0). Every NOCS instance has diagonal 1;
   if the reference were the mean of unit-diagonal cameras, a unit-diagonal solid would fit it.
2. Where the fitted solid and the reference disagree: the distances from reference points to the
   fitted surface (the halo of a decoded mean).
3. Whether a spread of proportions could shrink a mean: barycentres (Chamfer, as
   datagen/priors.py builds them, and Wasserstein-2, which averages matched points) of 16
   unit-diagonal solids whose H, D, r, L are log-normally spread with sigma 0 ... 0.7.

Prints three markdown tables (Chamfer x 1e-3) and a line of halo quantiles; a few minutes on one core.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy.optimize import linear_sum_assignment, minimize
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.priors import REFERENCE  # noqa: E402
from datagen.priors import chamfer, chamfer_barycentre, load_priors  # noqa: E402

# Start of every fit: the proportions read off the reference's slices (NOCS units).
START = np.array([0.57, 0.37, 0.18, 0.14, 0.10, -0.02, 0.02, 0.08])


def solid_points(p: np.ndarray, n: int = 2048, seed: int = 0) -> np.ndarray:
    """(n, 3) surface points of the box + lens solid ``p`` = (W, H, D, r, L, lens y, lens z, front x),
    centred on its bounding box."""
    W, H, D, r, L, ly, lz, fx = np.abs(p[:5]).tolist() + list(p[5:])
    body = trimesh.creation.box((D, H, W))
    body.apply_translation((fx - D / 2, 0.0, 0.0))
    lens = trimesh.creation.cylinder(radius=r, height=L, sections=32)
    lens.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    lens.apply_translation((fx + L / 2, ly, lz))
    pts, _ = trimesh.sample.sample_surface(trimesh.util.concatenate([body, lens]), n, seed=seed)
    return pts - (pts.max(0) + pts.min(0)) / 2


def diagonal(pts: np.ndarray) -> float:
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def fit(reference: np.ndarray, diag: float | None) -> tuple[np.ndarray, float]:
    """Best solid parameters and their Chamfer distance; ``diag`` fixes the solid's box diagonal."""

    def cost(p):
        pts = solid_points(p)
        if diag is not None:
            pts = pts * (diag / diagonal(pts))
        return chamfer(pts, reference)

    res = minimize(cost, START, method="Nelder-Mead", options=dict(maxiter=800, xatol=1e-3, fatol=1e-7))
    return res.x, float(res.fun)


def random_solid(rng: np.random.Generator, sigma: float) -> np.ndarray:
    """A unit-diagonal solid around the reference's proportions, log-normally spread by ``sigma``."""
    H = 0.65 * np.exp(rng.normal(0, sigma))
    D = 0.32 * np.exp(rng.normal(0, sigma))
    r = 0.39 * H * np.exp(rng.normal(0, sigma / 2))
    L = 0.18 * np.exp(rng.normal(0, sigma))
    pts = solid_points(np.array([1.0, H, D, r, L, -0.05 * H, 0.04, 0.0]), 1024, int(rng.integers(1 << 30)))
    return pts / diagonal(pts)


def w2_barycentre(shapes: list[np.ndarray], init: np.ndarray, iterations: int = 6) -> np.ndarray:
    """Free-support Wasserstein-2 barycentre of equal-size point sets (exact matchings)."""
    X = init.copy()
    for _ in range(iterations):
        acc = np.zeros_like(X)
        for s in shapes:
            rows, cols = linear_sum_assignment(cdist(X, s, "sqeuclidean"))
            acc[rows] += s[cols]
        X = acc / len(shapes)
    return X


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=str(REFERENCE))
    args = ap.parse_args()
    ref = load_priors(args.reference)[2].astype(np.float64)
    ext = np.round(ref.max(0) - ref.min(0), 3).tolist()
    print(f"reference camera: box extents {ext}, diagonal {diagonal(ref):.3f}")

    print("\n| box + lens solid | box diagonal | Chamfer to the reference | H / W | D / W | r / H | L / W |")
    print("|---|---|---|---|---|---|---|")
    free = None
    for diag in (None, 0.75, 0.85, 0.9, 1.0):
        p, cd = fit(ref, diag)
        W, H, D, r, L = np.abs(p[:5])
        shown = diagonal(solid_points(p)) if diag is None else diag
        print(f"| {'free size' if diag is None else 'fixed size'} | {shown:.3f} | {cd * 1e3:.2f} | "
              f"{H / W:.2f} | {D / W:.2f} | {r / H:.2f} | {L / W:.2f} |", flush=True)
        if diag is None:
            free = p

    surface = solid_points(free, 20000)
    d, _ = cKDTree(surface).query(ref)
    q = np.quantile(d, [0.5, 0.75, 0.9, 0.99])
    print("\nreference points to the free-size solid's surface: median {:.3f}, 75 % {:.3f}, 90 % {:.3f}, "
          "99 % {:.3f}".format(*q))

    print("\n| proportion spread sigma | Chamfer barycentre: to the reference | its diagonal "
          "| W2 barycentre: to the reference | its diagonal |")
    print("|---|---|---|---|---|")
    for sigma in (0.0, 0.35, 0.7):
        rng = np.random.default_rng(0)
        shapes = [random_solid(rng, sigma) for _ in range(16)]
        Xc, _ = chamfer_barycentre(shapes, 30)
        Xw = w2_barycentre(shapes, Xc)
        print(f"| {sigma} | {chamfer(Xc, ref) * 1e3:.2f} | {diagonal(Xc):.3f} | "
              f"{chamfer(Xw, ref) * 1e3:.2f} | {diagonal(Xw):.3f} |", flush=True)


if __name__ == "__main__":
    main()
