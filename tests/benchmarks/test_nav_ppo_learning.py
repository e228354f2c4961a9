"""benchmarks/nav_ppo_learning.py's shared cell loop (also neuro_pilot.py's) and its curve bins:
done cells are skipped, rows of other code refused, curves binned by episode weight."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from nav_ppo_learning import curve_points, read_rows, run_cells  # noqa: E402

from tbro.io import atomic_write_csv  # noqa: E402
from tbro.provenance import provenance  # noqa: E402


def _fake_cell(calls: list[tuple[str, int]], code: str):
    def run_cell(name: str, seed: int) -> tuple[dict, list[dict]]:
        calls.append((name, seed))
        row = {"arm": name, "seed": seed, "test_success": 0.5, "code_hash": code}
        curve = [{"arm": name, "seed": seed, "frames": 10, "episodes": 1, "ep_success": 1.0}]
        return row, curve

    return run_cell


def test_run_cells_trains_the_missing_cells_once_and_writes_rows_curves_and_table(tmp_path):
    out = tmp_path / "pilot.csv"
    code = provenance()["code_hash"]
    calls: list[tuple[str, int]] = []
    args = (out, "arm", ["a", "b"], [0, 1], _fake_cell(calls, code), lambda r: "ok",
            lambda: "table\n")
    run_cells(*args)
    assert calls == [("a", 0), ("b", 0), ("a", 1), ("b", 1)]  # seed by seed
    assert [(r["arm"], r["seed"]) for r in read_rows(out)] == [("a", "0"), ("b", "0"),
                                                                ("a", "1"), ("b", "1")]
    assert len(read_rows(tmp_path / "pilot_curves.csv")) == 4
    assert (tmp_path / "pilot.md").read_text() == "table\n"
    run_cells(*args)  # resumed: every cell is done, none trains again
    assert len(calls) == 4


def test_run_cells_refuses_a_csv_with_rows_of_other_code(tmp_path):
    out = tmp_path / "pilot.csv"
    atomic_write_csv(out, [{"arm": "a", "seed": 0, "code_hash": "0123456789ab"}])
    calls: list[tuple[str, int]] = []
    with pytest.raises(SystemExit, match="other code"):
        run_cells(out, "arm", ["b"], [0], _fake_cell(calls, provenance()["code_hash"]),
                  lambda r: "", lambda: "")
    assert calls == []


def test_curve_points_weights_each_bin_by_its_episodes():
    curves = [  # seed 0: two logs in bin 0 (1 of 1 and 0 of 3 episodes), one in bin 1
        {"arm": "a", "seed": "0", "frames": "10", "episodes": "1", "ep_success": "1.0"},
        {"arm": "a", "seed": "0", "frames": "40", "episodes": "3", "ep_success": "0.0"},
        {"arm": "a", "seed": "0", "frames": "60", "episodes": "2", "ep_success": "0.5"},
        {"arm": "a", "seed": "1", "frames": "90", "episodes": "0", "ep_success": "nan"},
        {"arm": "b", "seed": "0", "frames": "10", "episodes": "5", "ep_success": "1.0"},
    ]
    pts = curve_points(curves, "a", np.array([0.0, 50.0, 100.0]), key="arm")
    np.testing.assert_allclose(pts[0], [0.25, 0.5])
    assert np.isnan(pts[1]).all()  # a bin without episodes has no Success
