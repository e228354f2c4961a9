"""scripts/frozen_checkout.sh: a clone at the named commit, a copied venv whose editable install
points at the new folder, and clear refusals of an unknown commit or an existing folder."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "frozen_checkout.sh"

pytestmark = pytest.mark.skipif(
    shutil.which("git") is None or not (REPO / ".git").exists(), reason="needs git and a clone")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True)


def head(path: Path, rev: str = "HEAD") -> str:
    return subprocess.run(["git", "-C", str(path), "rev-parse", rev], capture_output=True,
                          text=True, check=True).stdout.strip()


def test_checks_out_the_named_commit(tmp_path: Path) -> None:
    parent = subprocess.run(["git", "-C", str(REPO), "rev-parse", "-q", "--verify", "HEAD~1"],
                            capture_output=True, text=True)
    if parent.returncode:
        pytest.skip("a shallow clone: no parent commit to check out")
    commit = parent.stdout.strip()
    out = run(commit, str(tmp_path / "frz"), "--no-setup")
    assert out.returncode == 0, out.stderr
    assert head(tmp_path / "frz") == commit
    assert f"frozen checkout of {commit[:10]}" in out.stdout


def test_refuses_an_unknown_commit_and_an_existing_folder(tmp_path: Path) -> None:
    out = run("0" * 40, str(tmp_path / "a"), "--no-setup")
    assert out.returncode == 1 and "COMMIT" in out.stderr and not (tmp_path / "a").exists()
    (tmp_path / "b").mkdir()
    out = run("HEAD", str(tmp_path / "b"), "--no-setup")
    assert out.returncode == 1 and "DIR" in out.stderr
    assert run("HEAD").returncode == 2 and "usage" in run("HEAD").stderr
    assert run("HEAD", str(tmp_path / "c"), "--bogus").returncode == 2


def test_a_copied_venv_points_at_the_new_folder(tmp_path: Path) -> None:
    # a stand-in venv: an executable python, a text file naming the source folder, bytecode
    src = tmp_path / "src"
    (src / ".venv" / "bin").mkdir(parents=True)
    py = src / ".venv" / "bin" / "python"
    py.write_text("#!/bin/sh\n")
    py.chmod(0o755)
    pth = src / ".venv" / "editable.pth"
    pth.write_text(f"{src}\n")
    pyc = src / ".venv" / "m.pyc"
    pyc.write_bytes(b"\x00\x01" + str(src).encode() + b"\x00")
    dest = tmp_path / "frz"
    out = run("HEAD", str(dest), "--venv-from", str(src))
    assert out.returncode == 0, out.stderr
    assert (dest / ".venv" / "editable.pth").read_text() == f"{dest}\n"
    assert (dest / ".venv" / "m.pyc").read_bytes() == pyc.read_bytes()  # bytecode untouched
    assert head(dest) == head(REPO)
