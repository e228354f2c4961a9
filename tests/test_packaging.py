"""A built (non-editable) wheel ships every module and data file: each folder of ``tbro/`` and
``domains/`` that holds code or data is listed in ``pyproject.toml``'s packages, and each data file
is matched by its package's ``package-data`` globs. An editable install (what the tests run on)
would hide a missing entry; a user's ``pip install tbro`` would not."""

import fnmatch
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
PACKAGE_DIRS = {"tbro": "tbro", **CONFIG.get("package-dir", {})}
SKIP = {"__pycache__"}
DOC_FILES = {"README.md"}


def _folders():
    """(package name, folder) for every folder under the package roots, without caches."""
    for name, rel in PACKAGE_DIRS.items():
        root = ROOT / rel
        for folder in [root, *sorted(p for p in root.rglob("*") if p.is_dir())]:
            parts = folder.relative_to(root).parts
            if SKIP.intersection(parts):
                continue
            yield ".".join((name, *parts)), folder


def test_every_folder_with_code_or_data_is_a_listed_package():
    listed = set(CONFIG["packages"])
    missing = []
    for name, folder in _folders():
        files = [p for p in folder.iterdir() if p.is_file() and p.name not in DOC_FILES]
        if files and name not in listed:
            missing.append(name)
    assert not missing, f"add to [tool.setuptools] packages: {missing}"


def test_every_data_file_is_matched_by_package_data():
    globs = CONFIG.get("package-data", {})
    unmatched = []
    for name, folder in _folders():
        for f in folder.iterdir():
            if not f.is_file() or f.suffix in {".py", ".pyc"} or f.name in DOC_FILES:
                continue
            if not any(fnmatch.fnmatch(f.name, g) for g in globs.get(name, [])):
                unmatched.append(str(f.relative_to(ROOT)))
    assert not unmatched, f"add to [tool.setuptools.package-data]: {unmatched}"


def test_the_listed_packages_exist():
    known = {name for name, _ in _folders()}
    assert set(CONFIG["packages"]) <= known
