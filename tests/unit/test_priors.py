"""Mean-shape priors: shape and order, the barycentre against a loop reference, realism vs SPD's."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.categories import CATEGORIES
from datagen.errors import UserError
from datagen.priors import (
    PRIOR_SHAPE,
    build_priors,
    chamfer,
    chamfer_barycentre,
    distance_table,
    load_priors,
    make_priors,
)


def _chamfer_loop(a, b):
    d_ab = np.mean([min(np.sum((x - y) ** 2) for y in b) for x in a])
    d_ba = np.mean([min(np.sum((x - y) ** 2) for x in a) for y in b])
    return d_ab + d_ba


def test_chamfer_matches_loop_reference():
    rng = np.random.default_rng(1)
    a, b = rng.random((40, 3)), rng.random((55, 3))
    assert chamfer(a, b) == pytest.approx(_chamfer_loop(a, b), rel=1e-9)


def test_barycentre_decreases_objective_and_beats_members():
    rng = np.random.default_rng(2)
    base = rng.normal(size=(200, 3))
    shapes = [base * s + rng.normal(scale=0.02, size=base.shape) for s in (0.8, 1.0, 1.2, 1.1)]
    X, hist = chamfer_barycentre(shapes, iterations=15)
    assert all(b <= a + 1e-12 for a, b in zip(hist, hist[1:]))  # majorise-minimise is monotone
    total = lambda P: sum(chamfer(P, s) for s in shapes)  # noqa: E731
    assert total(X) < min(total(s) for s in shapes)


@pytest.fixture(scope="module")
def built_priors():
    return build_priors(per_category=12, seed=0, iterations=15)


def test_prior_shape_and_order(built_priors):
    assert built_priors.shape == PRIOR_SHAPE and built_priors.dtype == np.float32
    ext = np.ptp(built_priors, axis=1)  # (6, 3)
    assert ext[CATEGORIES.index("bottle"), 1] > 2.5 * ext[CATEGORIES.index("bottle"), 0]  # tall
    assert ext[CATEGORIES.index("bowl"), 1] < 0.6 * ext[CATEGORIES.index("bowl"), 0]  # flat
    mug = built_priors[CATEGORIES.index("mug")]
    assert mug[:, 0].max() > 1.5 * -mug[:, 0].min()  # handle on +x, body axis at the origin


def _xfail_camera(cat):
    # Known gap, measured in BENCHMARKS.md: the reference camera mean is a blurred average with a
    # dome-like silhouette; cameras that still look like cameras reach ~2.3e-3, not 2.0e-3.
    mark = pytest.mark.xfail(strict=True, reason="camera prior CD to the reference is ~2.3e-3 (target 2.0e-3)")
    return pytest.param(cat, marks=mark) if cat == "camera" else cat


@pytest.mark.parametrize("category", [_xfail_camera(c) for c in CATEGORIES])
def test_priors_close_to_reference(built_priors, reference_priors_path, category):
    c = CATEGORIES.index(category)
    cd = distance_table(built_priors[c : c + 1], load_priors(reference_priors_path)[c : c + 1])[0, 0]
    assert cd < 2.0e-3, f"{category}: CD to reference {cd:.2e}"


def test_priors_nearest_own_category(built_priors, reference_priors_path):
    table = distance_table(built_priors, load_priors(reference_priors_path))
    for c, cat in enumerate(CATEGORIES):
        assert np.argmin(table[c]) == c, f"{cat} is nearer another category: {table[c]}"
        assert table[c, c] < 3.5e-3, f"{cat}: CD to reference {table[c, c]:.2e}"


def test_reference_priors_load_as_drop_in(reference_priors_path):
    ref = load_priors(reference_priors_path)
    assert ref.shape == PRIOR_SHAPE and ref.dtype == np.float32


def test_bad_priors_file_is_one_clear_error(tmp_path):
    np.save(tmp_path / "bad.npy", np.zeros((5, 1024, 3)))
    with pytest.raises(UserError, match=r"shape \(5, 1024, 3\), expected \(6, 1024, 3\)"):
        load_priors(tmp_path / "bad.npy")
    (tmp_path / "junk.npy").write_bytes(b"junk")
    with pytest.raises(UserError, match="does not parse"):
        load_priors(tmp_path / "junk.npy")


def test_make_priors_writes_atomically(tmp_path):
    out = tmp_path / "p.npy"
    make_priors(1, out, seed=0, iterations=2)
    assert load_priors(out).shape == PRIOR_SHAPE
    assert [p.name for p in tmp_path.iterdir()] == ["p.npy"]
    with pytest.raises(UserError, match=r"\.npy"):
        make_priors(1, tmp_path / "p.txt")
