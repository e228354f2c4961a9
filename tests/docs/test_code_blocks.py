"""Every code block of the site runs: each page's ``python`` blocks, in order, as one module.

Blocks that are not Python (shell commands, TOML, diagrams) must say so (```bash, ```toml,
```text); a block without a language is an error, so nothing escapes execution by accident.
The pages are taken as the site renders them (includes expanded), from a scratch folder.
"""

import importlib.util
import re
import sys

import pytest
from docsite import DOCS, ROOT, load_hooks

import tbro

PAGES = sorted(p for p in DOCS.rglob("*.md") if "_tools" not in p.parts)
NOT_RUN = {"bash", "toml", "text"}
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```\s*$", flags=re.S | re.M)
hooks = load_hooks()


def _blocks(page):
    text = hooks.expand(page.read_text(), page.name)
    return [(m.group(1), m.group(2), text[: m.start()].count("\n") + 2) for m in FENCE.finditer(text)]


def test_the_pages_hold_python_to_run():
    counts = {p.relative_to(DOCS).as_posix(): sum(lang == "python" for lang, _, _ in _blocks(p))
              for p in PAGES}
    assert sum(counts.values()) >= 25, counts
    for page in ("getting-started.md", "tutorial/own-domain.md", "concepts/layers.md"):
        assert counts[page] >= 2, page


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(DOCS).as_posix())
def test_page_code_blocks_run(page, tmp_path, monkeypatch):
    blocks = _blocks(page)
    untagged = [line for lang, _, line in blocks if lang not in NOT_RUN | {"python"}]
    assert not untagged, f"{page.name}: blocks at lines {untagged} need a language (python runs)"
    code = [(body, line) for lang, body, line in blocks if lang == "python"]
    if not code:
        return
    # one module per page, from a file, so inspect (field docs, dataclasses) sees the source
    source = "".join(f"# --- {page.relative_to(ROOT)} line {line}\n{body}\n" for body, line in code)
    name = "docs_" + re.sub(r"\W", "_", page.relative_to(DOCS).with_suffix("").as_posix())
    path = tmp_path / f"{name}.py"
    path.write_text(source)
    monkeypatch.chdir(tmp_path)  # runs write their folders here
    monkeypatch.setattr(tbro.registry, "_REGISTERED", dict(tbro.registry._REGISTERED))
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
