"""Domain discovery: the ``tbro.domains`` entry-point group plus in-process registration."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from importlib.metadata import entry_points
from pathlib import Path

from tbro.domain import Domain

GROUP = "tbro.domains"
_REGISTERED: dict[str, type[Domain]] = {}


def register_domain(cls: type[Domain]) -> type[Domain]:
    """Register a Domain class under ``cls.name`` (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Domain)) or not cls.name:
        raise TypeError("register_domain expects a Domain subclass with a non-empty name")
    _REGISTERED[cls.name] = cls
    return cls


def available_domains() -> dict[str, str]:
    """Map of domain name → where it comes from (entry point target or 'registered')."""
    out = {ep.name: ep.value for ep in entry_points(group=GROUP)}
    out.update({k: "registered" for k in _REGISTERED})
    return dict(sorted(out.items()))


def _load_target(target: str) -> type[Domain]:
    mod_name, _, attr = target.partition(":")
    if mod_name.endswith(".py"):
        path = Path(mod_name)
        if not path.exists():
            raise ValueError(f"domain file {mod_name!r} does not exist")
        spec = importlib.util.spec_from_file_location(path.stem, path)
        if spec is None or spec.loader is None:
            raise ValueError(f"cannot import domain file {mod_name!r}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up here
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(mod_name)
    cls = getattr(module, attr, None)
    if not (isinstance(cls, type) and issubclass(cls, Domain)):
        raise ValueError(f"{target!r} does not name a tbro Domain class")
    if mod_name.endswith(".py"):  # worker processes re-load it from the same file
        cls.__tbro_target__ = f"{Path(mod_name).resolve()}:{attr}"
    return cls


def get_domain(name: str) -> type[Domain]:
    """The Domain class called ``name``, or one given as ``module:Class`` / ``file.py:Class``."""
    if name in _REGISTERED:
        return _REGISTERED[name]
    for ep in entry_points(group=GROUP):
        if ep.name == name:
            return ep.load()
    if ":" in name:
        return _load_target(name)
    raise ValueError(f"unknown domain {name!r}; available: {sorted(available_domains())} "
                     "(or give module:Class / path/to/file.py:Class)")
