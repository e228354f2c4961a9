"""Typed configs: frozen dataclasses built from mappings, where an unknown key is an error."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except (TypeError, ValueError) as exc:
                errors.append(str(exc))
        raise ValueError(f"config key '{key}': {value!r} matches none of {tp} ({'; '.join(errors)})")
    if origin is typing.Literal:
        if value not in args:
            raise ValueError(f"config key '{key}' must be one of {list(args)}, got {value!r}")
        return value
    if origin in (tuple, list):
        if isinstance(value, str):
            value = [v for v in value.split(",") if v != ""]
        if not isinstance(value, (list, tuple)):
            value = [value]
        inner = args[0] if args else Any
        seq = [_coerce(v, inner, key) for v in value]
        return tuple(seq) if origin is tuple else seq
    if tp is bool:
        if isinstance(value, str):
            low = value.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"config key '{key}' must be a boolean, got {value!r}")
        return bool(value)
    if tp in (int, float):
        if isinstance(value, bool):
            raise ValueError(f"config key '{key}' must be {tp.__name__}, got a boolean")
        try:
            out = tp(value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"config key '{key}' must be {tp.__name__}, got {value!r}") from exc
        if tp is int and float(value) != out:
            raise ValueError(f"config key '{key}' must be an integer, got {value!r}")
        return out
    if tp is str:
        return str(value)
    if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):
        return from_dict(tp, value)
    return value


def from_dict(cls: type[T], mapping: Mapping[str, Any] | None = None, **overrides: Any) -> T:
    """Build dataclass ``cls`` from ``mapping`` (+ overrides), coercing types.

    Unknown keys raise ``KeyError`` naming the key and listing the valid ones, so a typo is
    an error rather than a silently ignored setting.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    data = {**(mapping or {}), **overrides}
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise KeyError(f"unknown config key(s) {unknown} for {cls.__name__}; valid keys: "
                       f"{sorted(fields)}")
    kwargs = {k: _coerce(v, hints[k], k) for k, v in data.items()}
    return cls(**kwargs)


def parse_value(text: str) -> Any:
    """Parse a command-line value: JSON (numbers, booleans, lists) if possible, else a string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-friendly dict of a dataclass config."""
    return dataclasses.asdict(config)
