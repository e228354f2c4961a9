"""scripts/sync_results.sh: a table's files and run folder come back from a frozen checkout and
are staged; writes in flight, worker locks, a finished model's checkpoint and (with
--skip-busy) the cells a worker is training do not; bad arguments are refused."""

from __future__ import annotations

import fcntl
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "sync_results.sh"

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True)


def write(path: Path, text: str = "x") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


@pytest.fixture
def repos(tmp_path: Path) -> tuple[Path, Path]:
    frozen, main = tmp_path / "frozen", tmp_path / "main"
    res = frozen / "benchmarks" / "results"
    write(res / "tab.csv", "a,b\n1,2\n")
    write(res / "tab.md", "| a |")
    write(res / "tab.csv.lock")
    write(res / "tab_run" / "cell_seed0" / "checkpoint.pt")
    write(res / "tab_run" / "cell_seed0" / ".checkpoint.pt.abc123.tmp")
    write(res / "tab_run" / "cell_seed1.lock" / "owner")
    write(res / "tab_run" / "models" / "e2e_seed0.pt")
    write(res / "tab_run" / "models" / "e2e_seed0.ckpt")  # finished: its .pt exists
    write(res / "tab_run" / "models" / "e2e_seed1.ckpt")  # running: kept, it resumes
    write(res / "other.csv")
    (main / "benchmarks" / "results").mkdir(parents=True)
    write(main / ".gitignore", "benchmarks/results/*_run/\n*.tmp\n")
    subprocess.run(["git", "init", "-q", str(main)], check=True)
    return frozen, main


def staged(repo: Path) -> set[str]:
    out = subprocess.run(["git", "-C", str(repo), "diff", "--cached", "--name-only"],
                         capture_output=True, text=True, check=True).stdout
    return set(out.split())


def test_copies_and_stages_the_table_without_temp_files_locks_or_finished_checkpoints(repos):
    frozen, main = repos
    out = run(str(frozen), "tab", "--into", str(main))
    assert out.returncode == 0, out.stderr
    r = "benchmarks/results/"
    assert staged(main) == {r + "tab.csv", r + "tab.md", r + "tab_run/cell_seed0/checkpoint.pt",
                            r + "tab_run/models/e2e_seed0.pt", r + "tab_run/models/e2e_seed1.ckpt"}
    assert (main / r / "tab.csv").read_text() == "a,b\n1,2\n"
    assert not (main / r / "other.csv").exists()  # another table's stem


def test_a_second_sync_updates_the_copies(repos):
    frozen, main = repos
    assert run(str(frozen), "tab", "--into", str(main)).returncode == 0
    write(frozen / "benchmarks" / "results" / "tab.csv", "a,b\n1,2\n3,4\n")
    assert run(str(frozen), "tab", "--into", str(main)).returncode == 0
    assert (main / "benchmarks" / "results" / "tab.csv").read_text() == "a,b\n1,2\n3,4\n"


@pytest.mark.parametrize(("stem", "why"), [("nothing", "nothing matches"),
                                           ("tab/x", "STEM must be a file-name prefix"),
                                           ("", "STEM must be a file-name prefix")])
def test_refuses_a_stem_that_names_no_table(repos, stem: str, why: str):
    frozen, main = repos
    out = run(str(frozen), stem, "--into", str(main))
    assert out.returncode != 0 and why in out.stderr


def test_refuses_a_folder_that_is_no_checkout(tmp_path: Path, repos):
    _, main = repos
    out = run(str(tmp_path / "nowhere"), "tab", "--into", str(main))
    assert out.returncode == 1 and "has no benchmarks/results" in out.stderr


@pytest.mark.skipif(shutil.which("flock") is None, reason="needs flock(1)")
def test_skip_busy_leaves_out_the_cells_a_live_worker_holds(repos):
    """A training cell (its CELL.lock held, as nav_baselines.py holds it) is left out; a cell
    whose lock file is there but free (a finished or dead worker) is copied."""
    frozen, main = repos
    run_dir = frozen / "benchmarks" / "results" / "tab_run"
    write(run_dir / "cell_seed2" / "checkpoint.pt")
    write(run_dir / "cell_seed2.lock")
    write(run_dir / "cell_seed0.lock")  # free: cell_seed0 is copied
    r = "benchmarks/results/"
    with open(run_dir / "cell_seed2.lock") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        out = run(str(frozen), "tab", "--skip-busy", "--into", str(main))
    assert out.returncode == 0, out.stderr
    assert "left out 1 busy cell(s): tab_run/cell_seed2" in out.stdout
    assert r + "tab_run/cell_seed0/checkpoint.pt" in staged(main)
    assert not (main / r / "tab_run" / "cell_seed2").exists()
    # lock released: the next sync (without or with --skip-busy) brings it
    out = run(str(frozen), "tab", "--skip-busy", "--into", str(main))
    assert out.returncode == 0 and "left out" not in out.stdout
    assert r + "tab_run/cell_seed2/checkpoint.pt" in staged(main)


def test_refuses_an_unknown_option(repos):
    frozen, main = repos
    out = run(str(frozen), "tab", "--into", str(main), "--bogus")
    assert out.returncode == 2 and "usage" in out.stderr
