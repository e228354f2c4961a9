"""benchmarks/storage_compare_runs.py: pairs two tables' cells, the cost difference is the mean of
the per-day loss differences, and mixed code versions or unpaired cells are refused."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from storage_compare_runs import compare, main  # noqa: E402

from tbro.report import loss_file  # noqa: E402

DAYS = 30


def table(root: Path, name: str, shift: float, cov: list[float], code: str = "c0de",
          seeds: tuple[int, ...] = (0, 1)) -> Path:
    """A table with e2e (and eto) rows per seed and its run folder's per-day loss files:
    e2e loss on day t of seed s = t + s + shift."""
    csv = root / f"{name}.csv"
    run = root / f"{name}_run"
    rows = []
    for s in seeds:
        days = np.arange(DAYS, dtype=float) + s + shift
        path = loss_file(run, "e2e", "box_add", 0.1, s)
        path.parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame({"index": range(DAYS), "loss": days}).to_csv(path, index=False)
        for method in ("eto", "e2e"):
            rows.append({"seed": s, "set": "box_add", "method": method, "alpha": 0.1,
                         "task_loss": days.mean(), "coverage": cov[s], "failed": False,
                         "code_hash": code, "commit": "0123456789ab"})
    pd.DataFrame(rows).to_csv(csv, index=False)
    return csv


def test_differences_are_hand_computed(tmp_path: Path) -> None:
    a = table(tmp_path, "a", 0.0, [0.80, 0.90])
    b = table(tmp_path, "b", -0.5, [0.85, 0.88])
    t = compare(a, b, "e2e")
    assert len(t) == 1
    r = t.iloc[0]
    assert r.seeds == 2 and r.days == DAYS
    assert r.task_loss_diff == pytest.approx(-0.5)
    assert r.ci_lo == pytest.approx(-0.5) and r.ci_hi == pytest.approx(-0.5)
    assert r.b_better_on == pytest.approx(1.0)
    assert r.coverage_a == pytest.approx(0.85) and r.coverage_b == pytest.approx(0.865)
    assert r.coverage_diff == pytest.approx(0.015)
    assert (r.coverage_diff_min, r.coverage_diff_max) == pytest.approx((-0.02, 0.05))
    assert r.seeds_b_covers_more == 1


def test_refuses_other_code_and_unpaired_cells(tmp_path: Path) -> None:
    a = table(tmp_path, "a", 0.0, [0.8, 0.9])
    b = table(tmp_path, "b", 0.0, [0.8, 0.9], code="other")
    with pytest.raises(SystemExit, match="code versions"):
        compare(a, b, "e2e")
    c = table(tmp_path, "c", 0.0, [0.8, 0.9], seeds=(0,))
    with pytest.raises(SystemExit, match="only one table"):
        compare(a, c, "e2e")
    with pytest.raises(SystemExit, match="no finished 'e2e_online' rows"):
        compare(a, a, "e2e_online")


def test_main_writes_the_table(tmp_path: Path) -> None:
    a = table(tmp_path, "a", 0.0, [0.8, 0.9])
    b = table(tmp_path, "b", 1.0, [0.8, 0.9])
    out = tmp_path / "out" / "cmp"
    assert main(["--a", str(a), "--b", str(b), "--label-a", "cal", "--label-b", "val_split",
                 "--out", str(out)]) == 0
    md = (tmp_path / "out" / "cmp.md").read_text()
    assert "val_split − cal $/day" in md and "+1.00 [+1.00, +1.00]" in md
    assert (tmp_path / "out" / "cmp.csv").exists() and (tmp_path / "out" / "cmp.json").exists()
