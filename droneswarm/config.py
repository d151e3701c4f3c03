"""Typed, nested configuration: defaults in dataclasses, overrides by dotted name.

A run's configuration is a tree of frozen dataclasses (SwarmConfig below holds one
section per library). Users change it with a JSON file (`--config FILE`) and with
`--set section.field=value` on the command line; an unknown section or field, or a value
of the wrong type, is a ConfigError naming it. The effective configuration is saved
next to every run's results (as_dict) so a replay can reproduce it.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from droneswarm.errors import ConfigError

T = TypeVar("T")


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(path: str, tp: Any, value: Any) -> Any:
    """Turn a JSON / command-line value into the field's declared type, or raise."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None or value == "none":
            return None
        return _coerce(path, args[0], value)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a table of fields, got {value!r}")
        return from_dict(tp, value, path)
    if origin is tuple:
        if isinstance(value, str):
            value = json.loads(value)
        targs = typing.get_args(tp)
        inner = targs[0] if targs else Any
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        items: list[Any] = list(value)
        return tuple(_coerce(f"{path}[{i}]", inner, v) for i, v in enumerate(items))
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "false", "0", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{path}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: expected an integer, got {value!r}") from None
        if not f.is_integer():
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return int(f)
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: expected a number, got {value!r}") from None
    if tp is str:
        return str(value)
    return value


def from_dict(cls: type[T], data: Mapping[str, Any], path: str = "") -> T:
    """Build dataclass `cls` from a mapping; unknown keys are errors naming them."""
    hints = _field_types(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        where = path or cls.__name__
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(names)}")
    kwargs = {k: _coerce(f"{path}.{k}" if path else k, hints[k], v) for k, v in data.items()}
    return cls(**kwargs)


def as_dict(obj: Any) -> Any:
    """The configuration as plain JSON-able data (for metadata and run folders)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: as_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [as_dict(v) for v in obj]
    return obj


def with_override(obj: T, dotted: str, value: Any) -> T:
    """A copy of `obj` with the field at dotted path `a.b.c` set to `value` (coerced)."""
    head, _, rest = dotted.partition(".")
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        raise ConfigError(f"{dotted}: not a configuration section")
    names = {f.name for f in dataclasses.fields(obj)}
    if head not in names:
        raise ConfigError(
            f"unknown configuration key {head!r} in {type(obj).__name__}; known: {sorted(names)}"
        )
    hints = _field_types(type(obj))
    current = getattr(obj, head)
    if rest:
        new = with_override(current, rest, value)
    else:
        new = _coerce(head, hints[head], value)
    return dataclasses.replace(obj, **{head: new})  # type: ignore[type-var]


def apply_overrides(obj: T, assignments: Iterable[str]) -> T:
    """Apply `key.path=value` strings in order (values parse as JSON when they can)."""
    for item in assignments:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set expects key.path=value, got {item!r}")
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        obj = with_override(obj, key.strip(), value)
    return obj


def load_config_file(cls: type[T], path: Path) -> T:
    """Read a JSON configuration file into `cls` (unknown keys rejected, named)."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"config file {path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: expected a JSON object at the top")
    return from_dict(cls, data)
