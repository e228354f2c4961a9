"""The site builds in strict mode; every public name of tbro has a docstring and renders."""

import html
import inspect
import re
import textwrap

import pytest
from docsite import DOCS, ROOT, load_hooks, mkdocs_build

import tbro

hooks = load_hooks()


def _text(page_html: str) -> str:
    """Visible text of an HTML fragment, whitespace collapsed."""
    return " ".join(html.unescape(re.sub(r"<[^>]+>", " ", page_html)).split())


def test_every_public_name_has_a_docstring():
    assert hooks.missing_docstrings() == []
    for name in tbro.__all__:
        assert (inspect.getdoc(getattr(tbro, name)) or "").strip(), name


def test_the_docstring_check_finds_a_missing_one():
    class Documented:
        """A class."""

        def method(self):
            """A method."""

        @property
        def prop(self):
            """A property."""

    class Child(Documented):
        def method(self):  # inherits the base's docstring, as help() shows
            return 1

        def bare(self):
            return 2

        @property
        def prop(self):
            return 3

        @property
        def bare_prop(self):
            return 4

    assert hooks._undocumented_members(Child) == ["bare", "bare_prop"]


def test_site_has_every_page_and_the_results_plots(site):
    nav_pages = re.findall(r":\s*(\S+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), flags=re.M)
    sources = sorted(p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")
                     if "_tools" not in p.parts)
    assert sorted(nav_pages) == sources  # every page is in the navigation, and only pages
    for page in sources:
        assert (site / page.replace(".md", ".html")).stat().st_size > 0, page
    plots = sorted(p.name for p in (ROOT / "benchmarks" / "results").glob("*.png"))
    assert plots and sorted(p.name for p in (site / "results").glob("*.png")) == plots
    storage = (site / "domains" / "storage.html").read_text()
    assert 'src="../results/storage_benchmark_task_loss_vs_alpha.png"' in storage


def test_included_results_tables_are_rendered(site):
    """Pages include the committed results files (not copies); their tables end up in the HTML."""
    included = 0
    for page in DOCS.rglob("*.md"):
        for path in re.findall(r"^<!-- include: (\S+) -->$", page.read_text(), flags=re.M):
            rows = [ln for ln in (ROOT / path).read_text().splitlines() if ln.startswith("|")]
            built = _text((site / page.relative_to(DOCS).with_suffix(".html")).read_text())
            for row in rows[:1] + rows[2:3]:  # the header and the first data row
                cells = [re.sub(r"[`*]", "", c).strip() for c in row.strip("|").split("|")]
                assert all(" ".join(c.split()) in built for c in cells if c), (page.name, path, row)
            included += 1
    assert included >= 15


@pytest.mark.parametrize("name", sorted(tbro.__all__))
def test_every_public_name_renders_with_its_docstring(site, name, _reference_pages):
    obj = getattr(tbro, name)
    anchor = f'id="{hooks.canonical_path(obj)}"'
    page = next((text for text in _reference_pages.values() if anchor in text), None)
    assert page is not None, f"{anchor} is in no API reference page"
    after = _text(page[page.index(anchor):][:30_000])
    first = re.sub(r":\w+:|`", "", inspect.getdoc(obj).split("\n\n")[0])
    words = [w for w in re.findall(r"[A-Za-z]{4,}", first)][:6]
    assert words and all(w in after for w in words), (name, words, after[:400])


def test_the_public_api_table_lists_every_name_with_its_signature(site):
    page = (site / "core_api.html").read_text()
    text = _text(page)
    for name in tbro.__all__:
        obj = getattr(tbro, name)
        assert 'href="reference/' in page and f"#{hooks.canonical_path(obj)}" in page, name
        try:  # the code's own signature, so e.g. PICNNPredictor's documented hidden= is the default
            sig = " ".join(str(inspect.signature(obj)).replace("'", "").split())
        except (TypeError, ValueError):  # modules; exceptions without an __init__ of their own
            continue
        assert f"{name} {sig}" in text, (name, sig)


@pytest.fixture(scope="module")
def _reference_pages(site):
    return {p.name: p.read_text() for p in (site / "reference").glob("*.html")}


def test_a_broken_reference_fails_the_strict_build(tmp_path):
    """The same plugins as the site, one page referring to a name that does not exist."""
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# Broken\n\nSee [`nothing`][tbro.no_such_name].\n\n::: tbro.errors\n")
    config = tmp_path / "mkdocs.yml"
    config.write_text(textwrap.dedent(f"""\
        site_name: broken
        docs_dir: {docs}
        plugins:
          - autorefs
          - mkdocstrings:
              handlers:
                python:
                  paths: [{ROOT}]
                  options:
                    docstring_style: null
                    extensions: ["{DOCS / '_tools' / 'griffe_tbro.py'}:TbroDocs"]
        """))
    proc = mkdocs_build(config, tmp_path / "site", cwd=tmp_path)
    assert proc.returncode != 0
    out = proc.stdout + proc.stderr
    assert "tbro.no_such_name" in out and "strict mode" in out
