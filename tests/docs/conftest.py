"""The documentation site, built once per test session in strict mode (as CI builds it)."""

import importlib.util
from pathlib import Path

import pytest
from docsite import ROOT, mkdocs_build


@pytest.fixture(scope="session")
def site(tmp_path_factory) -> Path:
    """The built site (fails the test, with mkdocs' warnings, if the strict build fails)."""
    if importlib.util.find_spec("mkdocs") is None:  # a failure, not a skip: CI must build it
        pytest.fail("mkdocs is not installed: bash scripts/setup.sh (or pip install -e '.[docs]')",
                    pytrace=False)
    out = tmp_path_factory.mktemp("site")
    proc = mkdocs_build(ROOT / "mkdocs.yml", out)
    if proc.returncode != 0:
        pytest.fail("mkdocs build --strict failed:\n" + proc.stderr[-6000:], pytrace=False)
    return out
