"""Typed configs: frozen dataclasses built from mappings, where an unknown key is an error.

Each config field carries its one-line doc next to it, as a string literal right under the field
(an attribute docstring, which the API reference renders) or as a ``#:`` comment on or above it;
:func:`field_docs` reads them, and ``tbro run DOMAIN --help`` lists them.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import textwrap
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


@functools.lru_cache(maxsize=64)
def _own_field_docs(cls: type) -> dict[str, str]:
    """Docs of the fields annotated in ``cls``'s own body (not its bases'), read from its source."""
    try:
        lines, _ = inspect.getsourcelines(cls)
    except (OSError, TypeError):  # no source (e.g. a class built at run time)
        return {}
    src = textwrap.dedent("".join(lines))
    body = ast.parse(src).body
    if not body or not isinstance(body[0], ast.ClassDef):
        return {}
    text = src.splitlines()
    stmts = body[0].body
    out: dict[str, str] = {}
    for i, stmt in enumerate(stmts):
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        doc = ""
        nxt = stmts[i + 1] if i + 1 < len(stmts) else None
        if (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            doc = nxt.value.value
        elif "#:" in text[stmt.end_lineno - 1]:  # trailing ``x: int = 1  #: doc``
            doc = text[stmt.end_lineno - 1].split("#:", 1)[1]
        else:  # ``#: doc`` lines right above the field
            above: list[str] = []
            j = stmt.lineno - 2
            while j >= 0 and text[j].strip().startswith("#:"):
                above.insert(0, text[j].strip()[2:])
                j -= 1
            doc = " ".join(above)
        paragraph = inspect.cleandoc(doc).split("\n\n", 1)[0]
        out[stmt.target.id] = " ".join(paragraph.split())
    return out


def field_docs(cls: type) -> dict[str, str]:
    """The one-line doc of every field of dataclass ``cls`` (``""`` where it has none).

    A field's doc is the first paragraph of the string literal right under it, or else of its
    ``#:`` comment (trailing, or the lines right above); a subclass that redeclares a field
    without a doc keeps its base's.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            docs.update({k: v for k, v in _own_field_docs(klass).items() if v})
    return {f.name: docs.get(f.name, "") for f in dataclasses.fields(cls) if f.init}


def field_defaults(cls: type) -> dict[str, Any]:
    """The default of every init field of dataclass ``cls`` (``dataclasses.MISSING`` if none)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
        else:
            out[f.name] = dataclasses.MISSING
    return out
