"""The reconstruction's Chamfer distance (SPD's table): a reconstructed model against the ground-truth model."""

from __future__ import annotations

import numpy as np


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Chamfer distance of point sets a (N, 3) and b (M, 3), NOCS units squared.

    ``mean_i min_j |a_i - b_j|^2 + mean_j min_i |a_i - b_j|^2`` (SPD's CD; papers report it x 1e3,
    i.e. "x 1e-3" units).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or b.ndim != 2 or b.shape[1] != 3 or not len(a) or not len(b):
        raise ValueError(f"a and b must have shapes (N, 3) and (M, 3) with N, M > 0, got {a.shape} and {b.shape}")
    from scipy.spatial import cKDTree  # here: scipy.spatial costs a fifth of a second to import

    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(np.mean(da ** 2) + np.mean(db ** 2))
