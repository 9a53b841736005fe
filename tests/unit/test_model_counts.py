"""Exact parameter counts of the published networks, and the config that names a network."""

from __future__ import annotations

import dataclasses
import typing

import pytest
import torch

from common.configtools import from_dict
from common.errors import UserError
from model.registry import ModelConfig, build_model, count_parameters


def test_6d_vit_has_the_authors_parameter_count() -> None:
    net = build_model(ModelConfig(rgb="pixelformer", point="pointformer", variant="paper"))
    counts = count_parameters(net)
    assert counts.total == 46_695_764
    assert counts.rgb_backbone == 36_264_962
    assert counts.point_backbone == 6_083_904
    assert counts.point_stem == 64 * 3 + 64 + 64 * 64 + 64  # the 3 -> 64 -> 64 MLP, counted outside


def test_spd_has_its_parameter_count() -> None:
    counts = count_parameters(build_model(ModelConfig(rgb="psp", point="mlp", variant="paper")))
    assert counts.total == 18_326_197
    assert counts.rgb_backbone == 13_975_139
    assert counts.point_backbone == 8_576 and counts.point_stem == 0


def test_counts_add_up_and_lite_is_smaller() -> None:
    for rgb, point in (("pixelformer", "pointformer"), ("psp", "mlp"), ("pvt", "pt")):
        lite = count_parameters(build_model(ModelConfig(rgb=rgb, point=point, variant="lite")))
        assert lite.total == lite.rgb_backbone + lite.point_backbone + lite.point_stem + lite.heads
        assert lite.total < 7_000_000


def test_config_is_a_frozen_dataclass_of_plain_fields() -> None:
    assert dataclasses.is_dataclass(ModelConfig) and ModelConfig.__dataclass_params__.frozen
    for name, tp in typing.get_type_hints(ModelConfig).items():
        assert tp in (str, int, float, bool), name
    cfg = ModelConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.rgb = "psp"  # type: ignore[misc]


def test_config_resolves_the_crop_size_and_validates() -> None:
    assert ModelConfig().img_size == 256
    assert ModelConfig(variant="lite").img_size == 128
    assert ModelConfig(variant="lite", img_size=96).img_size == 96
    bad_fields = ({"rgb": "resnet"}, {"point": "pointnet"}, {"variant": "huge"}, {"img_size": 100}, {"n_pts": 0})
    for bad in bad_fields:
        with pytest.raises(ValueError, match="ModelConfig"):
            ModelConfig(**bad)


def test_config_loads_with_the_generic_loader() -> None:
    cfg = from_dict(ModelConfig, {"rgb": "psp", "point": "mlp", "variant": "lite", "nv_prior": 512})
    assert cfg == ModelConfig(rgb="psp", point="mlp", variant="lite", img_size=128, nv_prior=512)
    assert from_dict(ModelConfig, dataclasses.asdict(cfg)) == cfg
    with pytest.raises(UserError, match="img_size"):
        from_dict(ModelConfig, {"img_size": 100})


def test_build_model_leaves_the_global_generator_alone() -> None:
    state = torch.get_rng_state()
    build_model(ModelConfig(rgb="psp", point="mlp", variant="lite"), seed=5)
    assert torch.equal(state, torch.get_rng_state())
