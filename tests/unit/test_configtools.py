"""YAML -> frozen dataclass loading: named errors for unknown keys and wrong types."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import pytest

from common.configtools import apply_overrides, config_hash, from_dict, load_config, save_config, to_dict
from common.errors import UserError


@dataclass(frozen=True)
class Inner:
    size: tuple[int, int] = (4, 4)
    name: str = "x"


@dataclass(frozen=True)
class Outer:
    lr: float = 1e-4
    epochs: int = 3
    inner: Inner = field(default_factory=Inner)
    tag: str | None = None


def test_roundtrip_and_types(tmp_path):
    cfg = from_dict(Outer, {"lr": 1, "inner": {"size": [2, 3]}})
    assert cfg.lr == 1.0 and isinstance(cfg.lr, float) and cfg.inner.size == (2, 3)
    save_config(cfg, tmp_path / "c.yaml")
    again = load_config(Outer, tmp_path / "c.yaml")
    assert again == cfg and config_hash(again) == config_hash(cfg)
    assert to_dict(cfg)["inner"]["size"] == [2, 3]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lr = 2.0  # type: ignore[misc]


def test_unknown_key_names_key_and_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("inner:\n  sise: [1, 2]\n")
    with pytest.raises(UserError, match=r"c\.yaml: unknown key 'inner\.sise'"):
        load_config(Outer, p)


@pytest.mark.parametrize("text,key", [("epochs: 2.5\n", "epochs"), ("lr: fast\n", "lr"),
                                      ("inner: {size: [1, 2, 3]}\n", "inner.size"), ("tag: 3\n", "tag"),
                                      ("epochs: true\n", "epochs")])
def test_wrong_type_names_key(tmp_path, text, key):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(UserError, match=f"key '{key}'"):
        load_config(Outer, p)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_config(Outer, tmp_path / "none.yaml")
    (tmp_path / "b.yaml").write_text("a: [1,\n")
    with pytest.raises(UserError, match="not valid YAML"):
        load_config(Outer, tmp_path / "b.yaml")


def test_overrides_set_nested_keys_without_touching_the_input():
    raw = {"name": "a", "model": {"rgb": "pixelformer"}}
    out = apply_overrides(raw, ["model.rgb=psp", "train.lr=1.0e-3", "train.sizes=[1, 2]", "name=b", "train.wd=3e-4"])
    assert out == {"name": "b", "model": {"rgb": "psp"}, "train": {"lr": 1e-3, "sizes": [1, 2], "wd": 3e-4}}
    assert raw == {"name": "a", "model": {"rgb": "pixelformer"}}


@pytest.mark.parametrize("item, words", [("model", "KEY=VALUE"), ("=3", "KEY=VALUE"), ("a..b=1", "KEY=VALUE"),
                                         ("name.x=1", "name is not a mapping"), ("a=[1", "not valid YAML")])
def test_bad_overrides_name_the_problem(item, words):
    with pytest.raises(UserError, match=words):
        apply_overrides({"name": "a"}, [item])
