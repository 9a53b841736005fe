"""The depth scale check on rendered frames: render -> decode -> back-project -> Umeyama -> check."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import ground_truth_items


def _ratios(tiny_world, shrink: float) -> tuple[np.ndarray, np.ndarray]:
    """Umeyama's scale over the true one, before and after the check, with the GT NOCS scaled by ``shrink``."""
    from pipelines.data.frames import read_frame
    from pipelines.pose.scale_check import FrameDepth, check_scale
    from pipelines.pose.umeyama_ransac import recover_pose

    before, after = [], []
    rng = np.random.default_rng(0)
    for source, item in ground_truth_items(tiny_world):
        frame = FrameDepth.from_mm(read_frame(item["prefix"]).depth, source.K)
        for s in item["samples"]:
            nocs = s["nocs"] * shrink  # a collapsed estimate: every point pulled towards the centre
            est = recover_pose(nocs, s["points"], s["raw_choose"], s["model"], rng)
            fixed = check_scale(est, nocs, s["points"], s["raw_choose"], s["model"], frame)
            before.append(est.scale / float(s["scale"]))
            after.append(fixed.scale / float(s["scale"]))
            np.testing.assert_allclose(fixed.sRT[:3, :3] / fixed.scale, est.sRT[:3, :3] / est.scale, atol=1e-9)
    return np.array(before), np.array(after)


def test_scale_check_keeps_true_poses(tiny_world) -> None:
    before, after = _ratios(tiny_world, 1.0)
    assert len(before) >= 10
    np.testing.assert_allclose(before, 1.0, atol=0.01)
    print("true NOCS, ratio after the check:", np.round(np.percentile(after, [0, 10, 50, 90, 100]), 3))
    k = after / before  # the factor the check chose
    assert np.median(k) == pytest.approx(1.0)
    assert np.mean(np.abs(k - 1) < 0.05) >= 0.9


def test_scale_check_undoes_collapsed_nocs(tiny_world) -> None:
    before, after = _ratios(tiny_world, 0.4)
    np.testing.assert_allclose(before, 2.5, rtol=0.01)
    print("collapsed NOCS, ratio after the check:", np.round(np.percentile(after, [0, 10, 50, 90, 100]), 3))
    assert np.mean((after > 0.75) & (after < 1.33)) >= 0.8
    assert np.all(after < 2.0)


def test_training_size_range_spans_the_instances_the_labels_show(tiny_world) -> None:
    """Against the library: a non-mug model's box diagonal is 1, so its size is its meta.scale."""
    import json

    from datagen.categories import CATEGORIES
    from datagen.nocs_io import read_label
    from pipelines.config import load_pipeline_config
    from pipelines.data.size_prior import admissible, check_size_range, training_size_range
    from pipelines.data.sources import train_sources
    from tests.helpers import write_config

    cfg = load_pipeline_config(write_config(tiny_world))
    sources = train_sources(cfg)
    got = check_size_range(training_size_range(sources))
    want: dict[int, list[float]] = {}
    for p in sources[0].prefixes:
        lab = read_label(f"{sources[0].root / p}_label.pkl")
        for c, name in zip(lab["class_ids"], lab["model_list"]):
            meta = json.loads((tiny_world / "meshes" / "models" / "train" / CATEGORIES[c - 1] / name /
                               "meta.json").read_text())
            want.setdefault(int(c) - 1, []).append(meta["scale"])
    for c in range(len(CATEGORIES)):
        if c not in want:
            assert np.isnan(got[c]).all() and admissible(got, c) is None
        elif CATEGORIES[c] != "mug":  # mugs are measured in SPD's mug frame, wider than the tight box
            np.testing.assert_allclose(got[c], [min(want[c]), max(want[c])], rtol=0.03)
            lo, hi = admissible(got, c)
            assert lo == pytest.approx(got[c, 0] / 1.25) and hi == pytest.approx(got[c, 1] * 1.25)
    # one label per source is enough to give a range; fewer than one frame is refused
    assert np.isfinite(training_size_range(sources, max_frames=1)).any()
    with pytest.raises(ValueError, match="max_frames"):
        training_size_range(sources, max_frames=0)
    with pytest.raises(ValueError, match=r"\(6, 2\)"):
        check_size_range(got[:5])
    bad = np.ones((len(CATEGORIES), 2))
    bad[0] = [0.3, 0.2]
    with pytest.raises(ValueError, match="smallest <= largest"):
        check_size_range(bad)


def test_eval_of_a_checkpoint_without_sizes_reads_them_from_the_training_labels(tiny_world, tmp_path) -> None:
    from pipelines.config import load_pipeline_config
    from pipelines.data.size_prior import training_size_range
    from pipelines.data.sources import train_sources
    from pipelines.run import _size_range
    from tests.helpers import write_config

    cfg = load_pipeline_config(write_config(tiny_world))
    stored = np.full((6, 2), 0.2)
    r, how = _size_range(cfg, {"size_range": stored.tolist()}, tmp_path / "last.pt")
    np.testing.assert_array_equal(r, stored)
    assert how == "within the checkpoint's training sizes"
    r, how = _size_range(cfg, {}, tmp_path / "last.pt")  # a checkpoint from before sizes were stored
    np.testing.assert_array_equal(r, training_size_range(train_sources(cfg)))
    assert how == "within the sizes of the config's training labels"
    elsewhere = load_pipeline_config(write_config(tmp_path))  # its frames were never rendered
    r, how = _size_range(elsewhere, {}, tmp_path / "last.pt")
    assert r is None and how.startswith("no size range")
    with pytest.raises(ValueError, match="size_range"):
        _size_range(cfg, {"size_range": [[0.2, 0.1]] * 6}, tmp_path / "last.pt")
