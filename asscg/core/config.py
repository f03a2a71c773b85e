"""Typed dataclass configs filled strictly from YAML files and ``a.b=value`` overrides.

The dataclasses are the single source of truth. Loading is strict: an unknown key fails with the list of valid
keys, a value of the wrong type fails naming the field, and each dataclass's ``__post_init__`` validates ranges.
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from pathlib import Path
from typing import Any, Mapping, Sequence, TypeVar

import dacite
import yaml

from .io import atomic_write_text

C = TypeVar("C")


class ConfigError(ValueError):
    """A config file or override does not fit its dataclass."""


def _dataclass_type(tp: Any) -> type | None:
    """The dataclass inside ``tp`` (also through ``X | None``), or None."""
    if dataclasses.is_dataclass(tp):
        return tp
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if dataclasses.is_dataclass(arg):
                return arg
    return None


def _is_sequence_type(tp: Any) -> bool:
    """``tuple[...]`` / ``list[...]``, also inside ``X | None``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_is_sequence_type(a) for a in typing.get_args(tp) if a is not type(None))
    return tp in (tuple, list) or origin in (tuple, list)


def _check_keys(cls: type, data: Mapping[str, Any], path: str, source: str = "config") -> None:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    for key, value in data.items():
        where = f"{path}.{key}" if path else key
        if key not in names:
            raise ConfigError(f"unknown config key {where!r}; valid keys{' of ' + path if path else ''}: {', '.join(names)}")
        if _is_sequence_type(hints[key]) and value is not None and not isinstance(value, (list, tuple)):
            # a bare scalar would be split into characters by the tuple cast
            raise ConfigError(f"{source}: field {where!r} expects a list, e.g. {where}=[0,1,2], got {value!r}")
        sub = _dataclass_type(hints[key])
        if sub is not None and isinstance(value, Mapping):
            _check_keys(sub, value, where, source)


def from_dict(cls: type[C], data: Mapping[str, Any] | None, *, source: str = "config", prefix: str = "") -> C:
    """Build ``cls`` from a plain mapping, strictly; ``prefix`` is where ``data`` sits in a larger config
    (e.g. ``"benchmark.options"``), used in error messages."""
    data = dict(data or {})
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {prefix or 'config'} must be a mapping, got {data!r}")
    _check_keys(cls, data, prefix, source)
    try:
        return dacite.from_dict(cls, data, config=dacite.Config(strict=True, cast=[tuple], type_hooks={float: _int_to_float}))
    except dacite.WrongTypeError as exc:
        where = f"{prefix}.{exc.field_path}" if prefix else exc.field_path
        raise ConfigError(f"{source}: field {where!r} expects {_type_name(exc.field_type)}, got {exc.value!r}") from None
    except dacite.DaciteError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except (TypeError, ValueError) as exc:  # __post_init__ validation
        raise ConfigError(f"{source}: {exc}") from None


def _int_to_float(value: Any) -> Any:
    # YAML writes 1 for 1.0; accept ints (not bools) where a float is expected, nothing else.
    return float(value) if isinstance(value, int) and not isinstance(value, bool) else value


_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def parse_overrides(overrides: Sequence[str]) -> dict[str, Any]:
    """``["a.b=3", "c=fast"]`` -> ``{"a": {"b": 3}, "c": "fast"}``; values are parsed as YAML scalars."""
    nested: dict[str, Any] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"override {item!r} has an empty key")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        if isinstance(value, str) and _NUMBER.match(value.strip()):
            value = float(value)  # YAML 1.1 reads "1e-3" as a string
        node = nested
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r} conflicts with another override of {part!r}")
        node[parts[-1]] = value
    return nested


def deep_merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top level")
    return data


def load_config(cls: type[C], path: str | Path | None = None, overrides: Sequence[str] = (),
                base: Mapping[str, Any] | None = None) -> C:
    """``base`` <- YAML file <- overrides, then strict construction of ``cls``."""
    data: dict[str, Any] = dict(base or {})
    source = "config"
    if path is not None:
        data = deep_merge(data, read_yaml(path))
        source = str(path)
    if overrides:
        data = deep_merge(data, parse_overrides(overrides))
    return from_dict(cls, data, source=source)


def to_dict(cfg: Any) -> dict[str, Any]:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def save_resolved(cfg: Any, out_dir: str | Path, name: str = "config.yaml") -> Path:
    """Write the resolved config beside a run's outputs (atomically)."""
    path = Path(out_dir) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
    return path
