"""Helpers of the documentation tests (``tests/docs/``): paths, the site's hooks, the build."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: where the browser test leaves its screenshots (git-ignored; CI keeps them as artefacts)
ARTIFACTS = ROOT / "tests" / "artifacts"


def load_hooks():
    """The site's MkDocs hooks module (``docs/_tools/hooks.py``): includes, tables, checks."""
    spec = importlib.util.spec_from_file_location("tbro_docs_hooks", DOCS / "_tools" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def mkdocs_build(config: Path, site_dir: Path, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """``mkdocs build --strict`` of ``config`` into ``site_dir`` (no network needed)."""
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                           str(config), "--site-dir", str(site_dir)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)
