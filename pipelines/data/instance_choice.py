"""Which instance of a frame a training sample takes: uniformly, or weighted by category.

A training sample is one instance of a random frame (SPD's recipe): the first instance, in a random
order, with enough valid pixels. ``instance_order`` gives that order.

- Uniform (every weight equal, the default): ``rng.permutation(n)``, SPD's draw, unchanged.
- Weighted (``train.category_weights``): the order of weighted sampling without replacement
  (Efraimidis and Spirakis, 2006): key_i = u_i^(1 / w_i) with u_i ~ U(0, 1), instances by descending
  key. The first instance of the order is instance i with probability w_i / sum_j w_j, and so is the
  first *valid* one among the valid instances, whichever others are invalid. Keys are compared as
  log(u_i) / w_i (the same order, no underflow).

So a category of weight 3 is taken three times as often as one of weight 1 from a frame that holds
both. Over the dataset its share of samples is bounded by how many frames hold it (measured shares
are in BENCHMARKS.md). Both ways draw from ``rng`` once per sample, whether or not an instance is
valid, so a sample built from the files and one built from the instance cache stay the same sample.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def weights_or_none(weights: Sequence[float] | None, n_cat: int) -> np.ndarray | None:
    """``weights`` as a float array (n_cat,), or None when they are uniform; ValueError unless positive and finite."""
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n_cat,) or not np.all(np.isfinite(w) & (w > 0)):
        raise ValueError(f"category weights must be positive and finite, one per category ({n_cat}), got {weights}")
    return None if np.all(w == w[0]) else w


def instance_order(rng: np.random.Generator, categories: Mapping[int, int], n: int,
                   weights: np.ndarray | None = None) -> np.ndarray:
    """Order (n,) of a frame's label instances 0..n-1 in which a sample tries them.

    weights: ``weights_or_none``'s array, or None for uniform (``categories`` is then not read);
    categories: {label index: 0-indexed category} of at least the instances that can be taken (others
    are never first).
    """
    if weights is None:
        return rng.permutation(n)
    u = rng.random(n)
    keys = np.full(n, -np.inf)
    for i, cat in categories.items():
        if not 0 <= i < n or not 0 <= cat < len(weights):
            raise ValueError(f"instance_order: instance {i} of category {cat} is outside {n} instances "
                             f"and {len(weights)} categories")
        keys[i] = np.log(u[i]) / weights[cat]
    return np.argsort(-keys, kind="stable")
