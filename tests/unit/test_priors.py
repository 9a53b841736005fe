"""Mean-shape priors: shape and order, the barycentre against a loop reference, realism vs SPD's."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import UserError
from datagen.categories import CATEGORIES
from datagen.priors import (
    PRIOR_SHAPE,
    build_priors,
    chamfer,
    chamfer_barycentre,
    distance_table,
    load_priors,
    make_priors,
    scale_aligned_chamfer,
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


# The priors are judged by the scale-aligned distance (decided; test below): SPD's camera mean is a
# camera of real proportions at 0.79 of unit size in a halo (BENCHMARKS.md, History), so the camera has no
# raw-distance test. The other five also meet the raw one.
@pytest.mark.parametrize("category", [c for c in CATEGORIES if c != "camera"])
def test_priors_close_to_reference(built_priors, reference_priors_path, category):
    c = CATEGORIES.index(category)
    cd = distance_table(built_priors[c : c + 1], load_priors(reference_priors_path)[c : c + 1])[0, 0]
    assert cd < 2.0e-3, f"{category}: CD to reference {cd:.2e}"


def test_priors_nearest_own_category(built_priors, reference_priors_path):
    table = distance_table(built_priors, load_priors(reference_priors_path))
    for c, cat in enumerate(CATEGORIES):
        assert np.argmin(table[c]) == c, f"{cat} is nearer another category: {table[c]}"
        assert table[c, c] < 5e-3, f"{cat}: CD to reference {table[c, c]:.2e}"
        others = np.delete(table[c], c)
        assert others.min() > 2 * table[c, c], f"{cat}: another category is not far: {table[c]}"


@pytest.mark.parametrize("category", CATEGORIES)
def test_prior_shapes_match_reference_at_best_scale(built_priors, reference_priors_path, category):
    c = CATEGORIES.index(category)
    ref = load_priors(reference_priors_path)[c].astype(np.float64)
    scale, cd = scale_aligned_chamfer(built_priors[c].astype(np.float64), ref)
    assert cd < 2.0e-3, f"{category}: CD to reference at the best scale {scale:.3f} is {cd:.2e}"
    assert 0.7 < scale <= 1.05, f"{category}: best scale {scale:.3f}"


def test_scale_aligned_chamfer_recovers_a_known_scale():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(512, 3)) * [0.3, 0.2, 0.1]
    s, cd = scale_aligned_chamfer(ref / 0.85, ref)
    assert abs(s - 0.85) <= 0.005 and cd < 1e-4
    assert scale_aligned_chamfer(ref, ref).scale == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"prior must be \(n, 3\)"):
        scale_aligned_chamfer(ref[:, :2], ref)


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


def test_cached_priors_belong_to_the_generator_that_built_them(tmp_path, monkeypatch):
    import datagen.library
    from pipelines.config import load_pipeline_config
    from pipelines.data.prepare import ensure_priors

    cfg = load_pipeline_config("configs/tiny.yaml", [f"data.meshes={tmp_path}", "priors.per_category=1",
                                                     "priors.iterations=1"])
    first, how = ensure_priors(cfg)
    assert len(list(tmp_path.glob("priors_*.npy"))) == 1 and "_g" in how
    again, _ = ensure_priors(cfg)  # cached
    np.testing.assert_array_equal(first, again)
    monkeypatch.setattr(datagen.library, "GENERATOR", "0" * 64)  # as after an edit to the shape code
    _, how = ensure_priors(cfg)
    assert len(list(tmp_path.glob("priors_*.npy"))) == 2
