"""Category mean shapes (the shape priors of SPD / 6D-ViT) from training-split instances.

Method: the Chamfer barycentre. The prior of a category is the point set X (1024, 3) that
minimises the summed Chamfer distance to the category's training instances,

    X* = argmin_X  sum_k  CD(X, Y_k),   CD(X, Y) = mean_i min_j |x_i - y_j|^2 + mean_j min_i |x_i - y_j|^2,

i.e. the Frechet mean of the shapes under the very distance with which priors are trained
(SPD's reconstruction loss) and judged. SPD gets its means by decoding the mean latent code of a
point autoencoder; that needs a trained network and inherits its decoder's bias, whereas the
barycentre is defined by the data and the metric alone and needs no training.

It is computed by majorise-minimise (the Chamfer analogue of Lloyd's k-means step): with the
nearest-neighbour assignments fixed, the objective is quadratic in X and each x_i moves to the
weighted average of the instance points assigned to it in both directions; re-assigning can
only lower the objective, so the iteration decreases monotonically. It starts from the medoid
instance (smallest summed Chamfer distance to the others).

Frames: NOCS canonical frame; mugs in SPD's mug frame (origin on the body axis), like the
reference priors in assets/spd_mean_shapes.npy (SPD, MIT licence).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from common.errors import UserError
from common.fileio import atomic_write
from datagen.categories import NOCS, CategorySet

PRIOR_SHAPE = (len(NOCS), 1024, 3)  # the NOCS six; a set of K categories has (K, 1024, 3)


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Mean squared nearest-neighbour distance, both ways (SPD's CD)."""
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(np.mean(da**2) + np.mean(db**2))


def chamfer_barycentre(shapes: list[np.ndarray], iterations: int = 30, init: np.ndarray | None = None
                       ) -> tuple[np.ndarray, list[float]]:
    """The Chamfer barycentre of point sets ``shapes`` [(n, 3), ...]; returns (X, objective history)."""
    if not shapes:
        raise ValueError("need at least one shape")
    for s in shapes:
        if s.ndim != 2 or s.shape[1] != 3:
            raise ValueError(f"each shape must be (n, 3), got {s.shape}")
    K = len(shapes)
    trees = [cKDTree(s) for s in shapes]
    if init is None:
        sub = [s[:: max(1, len(s) // 256)] for s in shapes]
        cost = np.zeros(K)
        for i in range(K):
            for j in range(i + 1, K):
                c = chamfer(sub[i], sub[j])
                cost[i] += c
                cost[j] += c
        init = shapes[int(np.argmin(cost))]
    X = np.array(init, dtype=np.float64)
    M = len(X)
    history = []
    for _ in range(iterations):
        num = np.zeros_like(X)
        den = np.zeros(M)
        obj = 0.0
        tree_x = cKDTree(X)
        for s, t in zip(shapes, trees):
            d1, nn1 = t.query(X)  # X -> Y_k: each x_i pulled to its nearest instance point
            d2, nn2 = tree_x.query(s)  # Y_k -> X: each instance point pulls its nearest x_i
            obj += np.mean(d1**2) + np.mean(d2**2)
            num += s[nn1] / M
            den += 1.0 / M
            np.add.at(num, nn2, s / len(s))
            den += np.bincount(nn2, minlength=M) / len(s)
        history.append(obj / K)
        X = num / den[:, None]
    return X, history


def category_point_sets(category: str, per_category: int, seed: int, categories: CategorySet = NOCS
                        ) -> list[np.ndarray]:
    """SPD point sets (1024, 3) of training instances 0..n-1; mugs in the mug frame. A mesh-folder category
    gives at most its train meshes."""
    from datagen.library import category_files, generate_instance

    cat = categories[category]
    if cat.from_meshes:
        per_category = min(per_category, len(category_files(cat)["train"]))
        if per_category == 0:
            raise UserError(f"category '{category}': {cat.meshes or cat.shapenet} has no train mesh to build its "
                            f"prior from")
    out = []
    for i in range(per_category):
        inst = generate_instance(category, "train", i, seed, categories)
        pts = inst.points.astype(np.float64)
        if category == "mug":
            pts = inst.meta.mug_s0 * (pts + np.asarray(inst.meta.mug_T0))
        out.append(pts)
    return out


def build_priors(per_category: int, seed: int = 0, iterations: int = 30, categories: CategorySet = NOCS
                 ) -> np.ndarray:
    """(K, 1024, 3) float32 priors in the set's order (the NOCS six: bottle, bowl, camera, can, laptop, mug)."""
    if per_category <= 0:
        raise UserError(f"--per-category must be positive, got {per_category}")
    priors = np.zeros((len(categories), *PRIOR_SHAPE[1:]), dtype=np.float32)
    for c, cat in enumerate(categories.names):
        X, _ = chamfer_barycentre(category_point_sets(cat, per_category, seed, categories), iterations)
        priors[c] = X
    return priors


def load_priors(path: str | Path, n_categories: int = len(NOCS)) -> np.ndarray:
    """Reads a priors file (built here or SPD's published mean shapes) and checks its shape (K, 1024, 3)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"priors file not found: {path}")
    try:
        arr = np.load(path)
    except (ValueError, OSError) as e:
        raise UserError(f"priors file does not parse: {path} ({e})") from None
    want = (n_categories, *PRIOR_SHAPE[1:])
    if arr.shape != want:
        raise UserError(f"priors file {path} has shape {arr.shape}, expected {want} (one prior per category)")
    if not np.all(np.isfinite(arr)):
        raise UserError(f"priors file {path} holds non-finite values")
    return arr.astype(np.float32)


def make_priors(per_category: int, out: str | Path, seed: int = 0, iterations: int = 30,
                categories: CategorySet = NOCS) -> np.ndarray:
    out = Path(out)
    if out.suffix != ".npy":
        raise UserError(f"--out must name a .npy file, got {out}")
    priors = build_priors(per_category, seed, iterations, categories)
    atomic_write(out, lambda p: np.save(p, priors))
    return priors


def distance_table(priors: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(6, 6) Chamfer distances: row = built prior, column = reference category."""
    return np.array([[chamfer(p, r) for r in reference] for p in priors])


class ScaledDistance(NamedTuple):
    scale: float  # the uniform scale about the origin applied to the prior
    chamfer: float  # Chamfer distance of the scaled prior to the reference


def scale_aligned_chamfer(prior: np.ndarray, reference: np.ndarray, lo: float = 0.6, hi: float = 1.2,
                          step: float = 0.005) -> ScaledDistance:
    """The Chamfer distance of ``prior`` (n, 3) to ``reference`` (m, 3) at the best uniform scale.

    Separates shape from size: SPD's means are decoded mean embeddings, smaller than the
    barycentres of unit-diagonal instances (by 4-6 % for most categories and 21 % for the camera,
    BENCHMARKS.md, History), so the raw distance mixes the two.
    The scale is searched on a grid of ``step`` over [lo, hi] (the cost is not convex in it).
    """
    for name, a in (("prior", prior), ("reference", reference)):
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"{name} must be (n, 3), got {a.shape}")
    if not 0 < lo < hi:
        raise ValueError(f"need 0 < lo < hi, got {lo}, {hi}")
    grid = np.arange(lo, hi + step / 2, step)
    costs = [chamfer(s * prior, reference) for s in grid]
    k = int(np.argmin(costs))
    return ScaledDistance(float(grid[k]), float(costs[k]))
