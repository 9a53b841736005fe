"""Frozen-dataclass configs loaded from YAML, with errors that name the key and the file.

Every config in the project is a tree of frozen dataclasses. ``load_config(cls, path)`` reads a
YAML file into it: an unknown key, a missing required key or a value of the wrong type raises
``UserError`` naming the dotted key and the file. ``to_dict`` gives the resolved config back as
plain data, which is written next to every output (``save_config``) and into checkpoints; a field
with ``metadata={"omit_default": True}`` is left out while it holds its default, so that a key
added later leaves the configs (and their hashes) that do not use it as they were.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import re
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from common.errors import UserError

T = TypeVar("T")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, key: str, where: str) -> Any:
    """Checks ``value`` against the annotation ``tp`` and converts lists to tuples."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        real = [a for a in args if a is not type(None)]
        if len(real) == 1:  # an optional value: its own error names the key inside it
            return _convert(real[0], value, key, where)
        classes = [a for a in real if dataclasses.is_dataclass(a)]
        if isinstance(value, dict) and len(classes) == 1:  # a mapping can only be that one: its errors name its keys
            return _convert(classes[0], value, key, where)
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, key, where)
            except UserError as e:
                errors.append(str(e))
        raise UserError(f"{where}: key '{key}' must be {_type_name(tp)}, got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise UserError(f"{where}: key '{key}' must be one of {list(args)}, got {value!r}")
        return value
    if hasattr(tp, "from_config"):  # a type that reads its own plain value (e.g. a mapping of free keys)
        return tp.from_config(value, key, where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise UserError(f"{where}: key '{key}' must be a mapping, got {value!r}")
        return _build(tp, value, key + ".", where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where}: key '{key}' must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]", where) for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise UserError(f"{where}: key '{key}' must have {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, f"{key}[{i}]", where) for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        if not isinstance(value, dict):
            raise UserError(f"{where}: key '{key}' must be a mapping, got {value!r}")
        kt, vt = args if args else (Any, Any)
        return {_convert(kt, k, key, where): _convert(vt, v, f"{key}.{k}", where) for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"{where}: key '{key}' must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where}: key '{key}' must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise UserError(f"{where}: key '{key}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise UserError(f"{where}: key '{key}' must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config annotation {tp!r} for key {key}")


def _build(cls: type[T], data: dict, prefix: str, where: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise UserError(f"{where}: unknown key '{prefix}{unknown[0]}' (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], prefix + name, where)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise UserError(f"{where}: missing required key '{prefix}{name}'")
    try:
        return cls(**kwargs)
    except ValueError as e:  # __post_init__ validation
        raise UserError(f"{where}: {e}") from None


def from_dict(cls: type[T], data: dict | None, where: str = "<config>", prefix: str = "") -> T:
    """Builds the dataclass ``cls`` from plain data, checking every key and type; errors name the keys
    ``prefix`` + key (``prefix`` as "section." when the data lies under a section of a larger file)."""
    return _build(cls, data or {}, prefix, where)


def read_yaml_mapping(path: str | Path, hint: str = "") -> dict:
    """The top-level mapping of a YAML file ({} for an empty file), or one clear error (``hint`` appended)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise UserError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if data is not None and not isinstance(data, dict):
        raise UserError(f"{path}: the top level must be a mapping{hint}")
    return data or {}


_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def apply_overrides(raw: dict, overrides: Sequence[str], where: str = "--set") -> dict:
    """``raw`` with each ``dotted.key=value`` of ``overrides`` set (values read as YAML scalars/lists).

    Missing intermediate mappings are created; the key names themselves are checked later, by the
    dataclass the mapping is read into, so a typo still fails naming the key.
    """
    out = copy.deepcopy(raw)
    for item in overrides:
        key, sep, text = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise UserError(f"{where}: expected KEY=VALUE with a dotted KEY (e.g. model.rgb=psp), got {item!r}")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise UserError(f"{where} {key}: the value {text!r} is not valid YAML") from None
        if isinstance(value, str) and _FLOAT.fullmatch(value.strip()):
            value = float(value)  # YAML 1.1 reads 3e-4 (no dot) as a string
        node = out
        for i, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise UserError(f"{where} {key}: {'.'.join(parts[:i + 1])} is not a mapping")
        node[parts[-1]] = value
    return out


def load_config(cls: type[T], path: str | Path) -> T:
    """Reads a YAML file into the frozen dataclass ``cls``."""
    return from_dict(cls, read_yaml_mapping(path), str(path))


def to_dict(cfg: Any) -> dict:
    """The resolved config as plain YAML/JSON-able data (tuples become lists)."""

    def plain(v: Any) -> Any:
        if hasattr(v, "to_config"):
            return v.to_config()
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)
                    if not (f.metadata.get("omit_default") and getattr(v, f.name) == f.default)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(cfg)


def config_hash(cfg: Any) -> str:
    """A short, stable hash of the resolved config."""
    blob = json.dumps(to_dict(cfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def save_config(cfg: Any, path: str | Path) -> None:
    """Writes the resolved config as YAML, atomically."""
    from common.fileio import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(to_dict(cfg), sort_keys=False))
