"""benchmarks/storage_picnn_solve.py: the side-by-side measures the same problem both ways (same
objective, same solutions and gradients), the stored zeros are really gone in the "dropped" data,
and the tables are written."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import storage_picnn_solve as sps  # noqa: E402

from tbro.layers import qp_backend  # noqa: E402


def test_side_by_side_solves_the_same_problem(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(sps, "WIDTHS", (16,))
    out = tmp_path / "s.json"
    assert sps.main(["--repeats", "1", "--batch", "2", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    solves = {r["solver"]: r for r in data["solves"]}
    assert set(solves) == {"piqp, structural", "piqp, dropped", "clarabel, structural",
                           "clarabel, dropped", "piqp dense"}
    r = solves["piqp, dropped"]
    assert r["A_values"] < 0.3 * r["A_structural"]
    assert r["iterations"] == solves["piqp, structural"]["iterations"]
    assert all(s["objective_diff"] < 1e-6 for s in data["solves"])
    (layer,) = data["layer"]
    assert layer["max_solution_diff"] < 1e-8
    assert layer["max_grad_diff"] <= 1e-7 * layer["max_grad"] and layer["max_grad"] > 1e-3
    assert layer["fd_relerr"] < 1e-4
    # the benchmark put the backend's helper back
    assert qp_backend.drop_explicit_zeros.__name__ == "drop_explicit_zeros"
    assert "| 16 | 2 |" in out.with_suffix(".md").read_text()


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(SystemExit, match="repeats"):
        sps.main(["--repeats", "0"])
