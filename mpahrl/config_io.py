"""Typed configs: frozen dataclasses loaded from YAML files, mappings and dotted overrides.

``load_config(MyConfig, "file.yaml", ["reward.mp_weight=0.5"])`` builds ``MyConfig`` from the
file's mapping with the overrides applied; nested dataclass fields take nested mappings; an
unknown key is a :class:`ConfigurationError` naming its dotted path and the known keys. A
``__post_init__`` of the dataclass validates values, as :class:`PlannerConfig` does.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any, TypeVar

from mpahrl.errors import ConfigurationError

T = TypeVar("T")


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls)}


def _dataclass_of(tp) -> type | None:
    """The dataclass inside ``tp`` (``X``, ``X | None``, ``Optional[X]``), else None."""
    if dataclasses.is_dataclass(tp):
        return tp
    for arg in typing.get_args(tp):
        if dataclasses.is_dataclass(arg):
            return arg
    return None


_SCALARS = (bool, int, float, str)


def _scalar_of(tp) -> tuple[type | None, bool]:
    """(the scalar type of ``tp``, whether None is allowed); (None, _) when ``tp`` is no plain
    scalar (mappings, tuples, unions of several types, Any)."""
    if tp in _SCALARS:
        return tp, False
    args = typing.get_args(tp)
    rest = [a for a in args if a is not type(None)]
    if args and len(rest) == 1 and len(rest) < len(args) and rest[0] in _SCALARS:
        return rest[0], True
    return None, False


def _coerce(tp, v, key: str):
    """``v`` as the scalar field type ``tp``: a number for a float field (YAML 1.1 reads
    ``1e-4`` as a string), a whole number for an int field; a value of another kind is a
    ConfigurationError naming the key."""
    want, optional = _scalar_of(tp)
    if want is None or (v is None and optional) or (type(v) is want):
        return v
    if want is float and isinstance(v, (int, str)) and not isinstance(v, bool):
        try:
            return float(v)
        except ValueError:
            pass
    if want is int and not isinstance(v, bool):
        try:
            f = float(v)
            if f.is_integer():
                return int(f)
        except (TypeError, ValueError):
            pass
    raise ConfigurationError(f"config key {key!r} takes a {want.__name__}, got {v!r}")


def from_dict(cls: type[T], data: dict[str, Any] | T | None, where: str = "") -> T:
    """``cls`` from a mapping (nested mappings for nested dataclasses); an instance passes through."""
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise ConfigurationError(
            f"{where or cls.__name__}: expected a mapping of {cls.__name__} fields, got {type(data).__name__}"
        )
    types = _field_types(cls)
    unknown = sorted(set(data) - set(types))
    if unknown:
        name = f"{where}.{unknown[0]}" if where else unknown[0]
        raise ConfigurationError(
            f"unknown config key {name!r} in {cls.__name__}; known keys: {', '.join(sorted(types))}"
        )
    kw = {}
    for k, v in data.items():
        sub = _dataclass_of(types[k])
        key = f"{where}.{k}" if where else k
        if sub is not None and isinstance(v, dict):
            v = from_dict(sub, v, key)
        elif isinstance(v, list):
            v = tuple(v)
        else:
            v = _coerce(types[k], v, key)
        kw[k] = v
    try:
        return cls(**kw)
    except TypeError as e:
        raise ConfigurationError(f"{where or cls.__name__}: {e}") from None


def to_dict(cfg) -> dict[str, Any]:
    """A plain mapping (tuples as lists) that ``from_dict`` reads back to an equal config."""

    def plain(v):
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """``key.sub=value`` strings applied to a nested mapping (values parsed as YAML scalars)."""
    import yaml

    out = dict(data)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigurationError(f"override {item!r} is not of the form key=value (e.g. reward.mp_weight=0.5)")
        parts = key.split(".")
        node = out
        for p in parts[:-1]:
            child = node.get(p)
            node[p] = dict(child) if isinstance(child, dict) else {}
            node = node[p]
        node[parts[-1]] = yaml.safe_load(text)
    return out


def read_yaml(path: Path | str) -> dict[str, Any]:
    import yaml

    try:
        d = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ConfigurationError(f"cannot read config {path}: {e}") from None
    if not isinstance(d, dict):
        raise ConfigurationError(f"{path}: expected a mapping at the top level, got {type(d).__name__}")
    return d


def load_config(cls: type[T], source: Path | str | dict | None = None, overrides=()) -> T:
    """``cls`` from a YAML file or mapping (or its defaults), with dotted ``overrides``."""
    if isinstance(source, (str, Path)):
        data = read_yaml(source)
    elif isinstance(source, dict):
        data = dict(source)
    elif source is None:
        data = {}
    else:
        data = to_dict(source)
    return from_dict(cls, apply_overrides(data, list(overrides)))
