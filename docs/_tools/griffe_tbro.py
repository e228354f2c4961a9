"""Griffe extension for tbro's API reference (loaded by mkdocstrings, see ``mkdocs.yml``).

* Sphinx roles in docstrings (``:class:`tbro.RobustLayer```, ``:meth:`update```) become
  mkdocstrings cross-references, resolved from the docstring's own scope, so a reference to a
  name that is not rendered fails the strict build instead of rendering as plain text.
* A method that overrides a documented base method without a docstring of its own shows the
  base's docstring (as ``help()`` does).
"""

from __future__ import annotations

import re
from typing import Any

from griffe import Class, Docstring, Extension, Module, Object

ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):`(~?)([\w.]+)`")


def _canonical(root: Object, path: str) -> str:
    """``path`` (``tbro.X.y``, possibly through re-exports) as the path it is rendered under."""
    obj: Object = root
    for part in path.split(".")[1:]:
        try:
            obj = obj.members[part]
            obj = obj.final_target if obj.is_alias else obj
        except Exception:  # noqa: BLE001 - unknown: leave it to the strict build to report
            return path
    return obj.path


def _target(obj: Object, name: str) -> str | None:
    """The rendered path of ``name`` as written in ``obj``'s docstring, or None (not tbro's)."""
    root = obj
    while root.parent is not None:
        root = root.parent
    if name == "tbro" or name.startswith("tbro."):
        return _canonical(root, name)
    head, _, rest = name.partition(".")
    scope: Object | None = obj
    while scope is not None:  # the object, its class, its module, ...
        if head in scope.members:
            member = scope.members[head]
            try:
                path = member.final_target.path if member.is_alias else member.path
            except Exception:  # noqa: BLE001 - an import from outside tbro
                return None
            if not path.startswith("tbro"):
                return None
            return _canonical(root, path + (f".{rest}" if rest else ""))
        scope = scope.parent
    return None


def _link_roles(obj: Object) -> None:
    if obj.docstring is None:
        return

    def repl(m: re.Match[str]) -> str:
        short, name = m.group(1), m.group(2)
        shown = name.rsplit(".", 1)[-1] if short else name
        target = _target(obj, name)
        return f"[`{shown}`][{target}]" if target else f"`{shown}`"

    obj.docstring.value = ROLE.sub(repl, obj.docstring.value)


def _walk(obj: Object) -> Any:
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member)


class TbroDocs(Extension):
    """Links Sphinx roles and inherits docstrings of undocumented overrides (see module doc)."""

    def on_package(self, *, pkg: Module, **kwargs: Any) -> None:
        objects = list(_walk(pkg))
        for obj in objects:  # inherit first, so inherited docstrings get their roles linked
            if ((obj.is_function or obj.is_attribute) and obj.docstring is None
                    and isinstance(obj.parent, Class)):
                for base in obj.parent.mro():
                    member = base.members.get(obj.name)
                    if member is not None and member.docstring is not None:
                        obj.docstring = Docstring(member.docstring.value, parent=obj)
                        break
        for obj in objects:
            _link_roles(obj)
