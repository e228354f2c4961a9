"""MkDocs hooks of tbro's documentation site (see ``mkdocs.yml``).

* ``<!-- include: benchmarks/results/NAME.md -->`` in a page is replaced by that committed
  results file, its headings demoted below the page's; a missing file fails the build.
* ``<!-- public-api -->`` becomes the table of every public name of ``tbro`` (signature and
  first docstring line, linked to its reference entry).
* ``<!-- config-keys: DOMAIN -->`` becomes the table of that domain's config keys (type, default,
  doc), generated from its config dataclass as ``tbro run DOMAIN --help`` is.
* The committed plots of ``benchmarks/results/`` are copied into the site under ``results/``.
* Every public name of ``tbro`` (``tbro.__all__``, their methods and properties, the members of
  the public modules) must have a docstring: a missing one is a warning, which fails the strict
  build (:func:`missing_docstrings`).
"""

from __future__ import annotations

import html
import inspect
import logging
import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.tbro")
ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "benchmarks" / "results"
INCLUDE = re.compile(r"^<!-- include: (\S+) -->$", flags=re.M)
CONFIG_KEYS = re.compile(r"^<!-- config-keys: (\S+) -->$", flags=re.M)
PUBLIC_API = re.compile(r"^<!-- public-api -->$", flags=re.M)


def _undocumented_members(cls: type) -> list[str]:
    """Public methods and properties of ``cls`` (its own) with no docstring, inherited included."""
    out = []
    for key, value in vars(cls).items():
        if key.startswith("_"):
            continue
        if isinstance(value, staticmethod | classmethod):
            value = value.__func__
        if not (isinstance(value, property) or inspect.isfunction(value)):
            continue
        docs = (inspect.getdoc(vars(c)[key]) for c in cls.__mro__ if key in vars(c))
        if not any((d or "").strip() for d in docs):  # its own, or the first base's that has one
            out.append(key)
    return out


def missing_docstrings() -> list[str]:
    """Every public name of ``tbro`` without a docstring: the names in ``tbro.__all__``, the
    classes and functions of the modules among them, and the public methods and properties of
    all these classes (an override without a docstring inherits its base's, as in ``help()``)."""
    import tbro

    out = []
    for name in tbro.__all__:
        obj = getattr(tbro, name)
        if not (inspect.getdoc(obj) or "").strip():
            out.append(f"tbro.{name}")
        if inspect.ismodule(obj):
            own = [(k, v) for k, v in vars(obj).items() if not k.startswith("_")
                   and (inspect.isfunction(v) or inspect.isclass(v))
                   and v.__module__ == obj.__name__]
            for key, value in own:
                if not (inspect.getdoc(value) or "").strip():
                    out.append(f"tbro.{name}.{key}")
                if inspect.isclass(value):
                    out += [f"tbro.{name}.{key}.{m}" for m in _undocumented_members(value)]
        elif inspect.isclass(obj):
            out += [f"tbro.{name}.{m}" for m in _undocumented_members(obj)]
    return out


def on_pre_build(config: Any) -> None:
    for name in missing_docstrings():
        log.warning("%s has no docstring: every public name of tbro must have one", name)


def on_files(files: Files, config: Any) -> Files:
    for png in sorted(RESULTS.glob("*.png")):
        files.append(File.generated(config, f"results/{png.name}", abs_src_path=str(png)))
    return files


def _include(match: re.Match[str], page: str) -> str:
    path = ROOT / match.group(1)
    if not path.is_file():
        log.warning("%s: included file %s does not exist", page, match.group(1))
        return match.group(0)
    text = path.read_text()
    text = re.sub(r"^(#+) ", lambda h: "#" * min(len(h.group(1)) + 2, 6) + " ", text, flags=re.M)
    return f"\n{text.strip()}\n\n*(from `{match.group(1)}`)*\n"


def _config_keys(match: re.Match[str], page: str) -> str:
    import tbro
    from tbro.cli import config_keys

    try:
        cls = tbro.get_domain(match.group(1))
    except Exception as exc:  # noqa: BLE001 - reported as a build warning
        log.warning("%s: config-keys of %s: %s", page, match.group(1), exc)
        return match.group(0)
    rows = ["| key | type | default | what it sets |", "|---|---|---|---|"]
    for key, tp, default, doc in config_keys(cls):
        if not doc:
            log.warning("%s: config key %s of %s has no doc", page, key, cls.name)
        rows.append(f"| `{key}` | <code>{_cell(tp)}</code> | <code>{_cell(default)}</code> | "
                    f"{_cell(doc)} |")
    return "\n" + "\n".join(rows) + "\n"


def canonical_path(obj: Any) -> str:
    """The dotted path under which the API reference renders ``obj`` (where it is defined)."""
    if inspect.ismodule(obj):
        return obj.__name__
    return f"{obj.__module__}.{obj.__qualname__}"


ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):`~?([\w.]+)`")


def _cell(text: str) -> str:
    """``text`` as HTML safe inside a Markdown table cell: code spans (and Sphinx roles) as
    ``<code>``, everything escaped, no raw pipes."""
    text = ROLE.sub(lambda m: f"`{m.group(1)}`", " ".join(text.split()))
    parts = re.split(r"(`+)(.+?)\1", text)  # text, ticks, code, text, ticks, code, ...
    out = []
    for i in range(0, len(parts), 3):
        out.append(html.escape(parts[i], quote=False))
        if i + 2 < len(parts):
            out.append(f"<code>{html.escape(parts[i + 2], quote=False)}</code>")
    return "".join(out).replace("|", "&#124;")


def _public_api() -> str:
    import tbro

    rows = ["| name | signature | what it is |", "|---|---|---|"]
    for name in sorted(tbro.__all__, key=str.lower):
        obj = getattr(tbro, name)
        doc = (inspect.getdoc(obj) or "").strip().split("\n\n")[0]
        sig = ""
        if inspect.isclass(obj) or inspect.isfunction(obj):
            try:
                sig = str(inspect.signature(obj)).replace("'", "")
            except (TypeError, ValueError):
                sig = ""
        kind = "module" if inspect.ismodule(obj) else "class" if inspect.isclass(obj) else "function"
        code = f"<code>{_cell(sig)}</code>" if sig else ""
        rows.append(f"| [`{name}`][{canonical_path(obj)}] | {code} | {kind}: {_cell(doc)} |")
    return "\n".join(rows) + "\n"


def expand(markdown: str, src: str = "<page>") -> str:
    """The page's Markdown as the site renders it: includes, config-key and public-API tables."""
    markdown = INCLUDE.sub(lambda m: _include(m, src), markdown)
    markdown = PUBLIC_API.sub(lambda m: _public_api(), markdown)
    return CONFIG_KEYS.sub(lambda m: _config_keys(m, src), markdown)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    return expand(markdown, page.file.src_uri)
