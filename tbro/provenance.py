"""Provenance of a results row: code version, config hash and library versions.

Every row a runner or benchmark writes carries :func:`provenance`, so a table can be checked
never to mix code versions. The code version is ``code_hash``, a hash of the installed ``tbro``
and ``domains`` sources (what produced the numbers, independent of commits that only add
results), next to the git commit when the code lives in a git checkout.
"""

from __future__ import annotations

import hashlib
import json
import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

_PACKAGES = ("tbro", "torch", "cvxpy", "cvxpylayers", "diffcp", "clarabel", "piqp", "numpy")


def config_hash(config: Any) -> str:
    """Short stable hash of a JSON-able config (keys sorted)."""
    blob = json.dumps(config, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


@lru_cache(maxsize=1)
def code_hash() -> str:
    """Short hash of the ``tbro`` and ``domains`` Python sources (path and content)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in ("tbro", "domains"):
        base = root / pkg
        if not base.is_dir():
            continue
        for f in sorted(base.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


@lru_cache(maxsize=1)
def git_commit() -> str:
    """The checkout's commit (with ``+dirty`` when tbro/ or domains/ have uncommitted changes)."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.check_output(["git", "rev-parse", "--short=10", "HEAD"], cwd=root,
                                         text=True, stderr=subprocess.DEVNULL).strip()
        dirty = subprocess.check_output(["git", "status", "--porcelain", "--", "tbro", "domains"],
                                        cwd=root, text=True, stderr=subprocess.DEVNULL).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def versions() -> dict[str, str]:
    """Versions of Python and of the libraries that shape the numbers (``-`` if not installed)."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "-"
    return out


def provenance(config: Any | None = None) -> dict[str, str]:
    """Columns for a results row: ``code_hash``, ``commit``, ``config_hash``, ``versions``."""
    return {"code_hash": code_hash(), "commit": git_commit(),
            "config_hash": config_hash(config) if config is not None else "-",
            "versions": json.dumps(versions(), sort_keys=True)}
