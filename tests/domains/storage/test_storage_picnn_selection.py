"""``benchmarks/storage_picnn_selection.py``: the PICNN (hidden, ε) sweep on the validation split,
its selection rule, resume and refusal of rows of other code."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

REPO = Path(__file__).resolve().parents[3]
DATA = REPO / ".." / "shared" / "data" / "pjm" / "storage_data.csv"
needs_data = pytest.mark.skipif(
    not DATA.is_file(),
    reason=f"PJM data not found at {DATA.resolve()} (shared/data/pjm/storage_data.csv)",
)
SMALL = ["--set", "n_train=300", "--set", "n_val=60", "--set", "n_cal=100",
         "--set", "test_frac=0.05", "--set", "epochs=3", "--set", "bound_check_days=10"]


def _script():
    spec = importlib.util.spec_from_file_location(
        "storage_picnn_selection", REPO / "benchmarks" / "storage_picnn_selection.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_choose_takes_the_best_validation_loss_where_the_learned_part_dominates() -> None:
    sel = _script()
    rows = pd.DataFrame({"picnn_hidden": [16, 16, 64, 64], "picnn_eps": [0.05, 0.01, 0.05, 0.01],
                         "eps_ratio": [1.8, 0.7, 1.2, 0.4],
                         "val_task_loss": [-30.0, -20.0, -31.0, -25.0]})
    best = sel.choose(rows)  # the two best losses have ratio > 1: excluded
    assert (best["picnn_hidden"], best["picnn_eps"]) == (64, 0.01)
    assert sel.choose(rows[rows["eps_ratio"] > 1]) is None


@needs_data
def test_sweep_rows_table_resume_and_refusal(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    sel = _script()
    out = tmp_path / "sel.csv"
    argv = ["--data-path", str(DATA), "--hiddens", "4", "--epss", "0.05,0.001",
            "--out", str(out), *SMALL]
    assert sel.main(argv) == 0
    rows = pd.read_csv(out)
    assert len(rows) == 2 and set(rows["picnn_eps"]) == {0.05, 0.001}
    assert (rows["picnn_hidden"] == 4).all() and (rows["seed"] == 0).all()
    assert np.isfinite(rows[["eps_ratio", "val_task_loss", "val_q"]].to_numpy()).all()
    assert rows["val_coverage"].between(0, 1).all() and (rows["epochs"] <= 3).all()
    # a smaller ε makes the ε-term a smaller share of the same kind of score
    r = rows.set_index("picnn_eps")["eps_ratio"]
    assert r[0.001] < r[0.05]
    assert rows["command"].str.startswith("python benchmarks/storage_picnn_selection.py").all()
    md = out.with_suffix(".md").read_text()
    assert "| picnn_hidden | picnn_eps | ε ratio |" in md and rows["commit"].iloc[0] in md
    assert ("Chosen" in md) == bool((rows["eps_ratio"] < 1).any())
    # a rerun skips the finished configurations
    before = out.read_text()
    assert sel.main(argv) == 0
    assert out.read_text() == before
    # rows of other code are refused
    bad = rows.assign(code_hash="0123456789")
    bad.to_csv(out, index=False)
    with pytest.raises(SystemExit, match="other code"):
        sel.main(argv)
