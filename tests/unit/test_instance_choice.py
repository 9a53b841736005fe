"""The instance a training sample takes from a frame: uniform as SPD's permutation, weighted by category."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.errors import UserError
from pipelines.config import CategoryWeights, load_pipeline_config
from pipelines.data.instance_choice import instance_order, weights_or_none

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "tiny.yaml"


def test_uniform_weights_keep_spds_permutation():
    for weights in (None, (2.0,) * 6):
        a = instance_order(np.random.default_rng(5), {0: 1, 1: 2, 2: 4}, 3, weights_or_none(weights, 6))
        np.testing.assert_array_equal(a, np.random.default_rng(5).permutation(3))


def _first_valid_frequencies(cats, valid, weights, draws, seed):
    rng = np.random.default_rng(seed)
    counts = np.zeros(len(cats))
    for _ in range(draws):
        order = instance_order(rng, {i: c for i, c in enumerate(cats)}, len(cats), weights_or_none(weights, 6))
        first = next(int(i) for i in order if valid[i])
        counts[first] += 1
    return counts / draws


def test_weighted_first_valid_instance_is_drawn_in_proportion_to_its_weight():
    cats = [0, 2, 2, 4, 5, 1]  # bottle, two cameras, laptop, mug, bowl
    weights = (1.0, 0.5, 3.0, 1.0, 2.0, 2.0)
    valid = [True, True, False, True, True, True]  # the second camera has too few pixels
    freq = _first_valid_frequencies(cats, valid, weights, 20000, 0)
    # reference: w_i / sum of the valid instances' weights (a loop over the instances)
    w = np.array([weights[c] if v else 0.0 for c, v in zip(cats, valid)])
    np.testing.assert_allclose(freq, w / w.sum(), atol=0.015)
    assert freq[2] == 0


def test_instances_missing_from_the_categories_are_never_first():
    rng = np.random.default_rng(1)
    for _ in range(200):
        order = instance_order(rng, {1: 0, 3: 5}, 4, weights_or_none((1.0, 1.0, 1.0, 1.0, 1.0, 4.0), 6))
        assert set(order[:2].tolist()) == {1, 3} and sorted(order.tolist()) == [0, 1, 2, 3]


def test_bad_weights_and_categories_are_named():
    with pytest.raises(ValueError, match="positive"):
        instance_order(np.random.default_rng(0), {0: 0}, 1, weights_or_none((1.0, -1.0, 1, 1, 1, 1), 6))
    with pytest.raises(ValueError, match="outside"):
        instance_order(np.random.default_rng(0), {0: 7}, 1, weights_or_none((1.0, 2.0, 1, 1, 1, 1), 6))
    with pytest.raises(ValueError, match="positive and finite"):
        instance_order(np.random.default_rng(0), {0: 0}, 1, weights_or_none((1.0, float("inf"), 1, 1, 1, 1), 6))
    for bad in (0.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="train.category_weights.mug"):
            CategoryWeights(mug=bad)


def test_the_config_reads_weights_by_category_name():
    cfg = load_pipeline_config(CONFIG, ["train.category_weights.camera=3", "train.category_weights.laptop=2"])
    assert cfg.train.category_weights.as_tuple() == (1.0, 1.0, 3.0, 1.0, 2.0, 1.0)
    with pytest.raises(UserError, match="laptops"):
        load_pipeline_config(CONFIG, ["train.category_weights.laptops=2"])
