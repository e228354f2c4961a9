"""End to end: ``tbro run power_grid --preset quick`` through the CLI (about 2 minutes)."""

import math
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[3]
PJM = ROOT.parent / "shared" / "data" / "pjm" / "storage_data.csv"
EXPECTED = {"set", "method", "alpha", "cost_usd_mean", "regret_usd_mean", "energy_usd_mean",
            "dss_violation_mean", "lin_violation_mean", "objective_usd_mean", "price_mse_mean",
            "coverage_mean", "seeds"}


@pytest.mark.slow
@pytest.mark.skipif(not PJM.exists(), reason=f"PJM data not found at {PJM}")
def test_quick_preset_end_to_end(tmp_path):
    pytest.importorskip("opendssdirect", reason="the case study re-solves dispatches in OpenDSS")
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TBRO_PJM_DATA": str(PJM)}
    cmd = [sys.executable, "-c", "import sys; from tbro.cli import main; sys.exit(main())",
           "run", "power_grid", "--preset", "quick", "--out", str(out), "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "realised cost, OpenDSS" in proc.stdout  # the case-study table is printed
    table = pd.read_csv(out / "case_study.csv")
    assert EXPECTED <= set(table.columns)
    assert set(table["method"]) == {"eto", "nominal", "oracle", "e2e", "e2e_gvm"}
    assert set(table["set"]) == {"box", "picnn"}
    for col in ("cost_usd_mean", "regret_usd_mean", "dss_violation_mean", "objective_usd_mean"):
        assert table[col].map(math.isfinite).all(), col
    robust = table["method"].isin(["eto", "e2e", "e2e_gvm"])
    assert table.loc[robust, "coverage_mean"].between(0, 1).all()
    assert (table.loc[table["method"] == "oracle", "regret_usd_mean"].abs() < 1e-9).all()
    results = pd.read_csv(out / "results.csv")
    # perfect foresight minimises the model's cost (LinDistFlow with margins) up to the LP's
    # linearisation of |V| in w: nothing does better by more than a cent per day
    best = results.groupby("method")["task_loss"].min()
    assert best["oracle"] <= best.min() + 1e-4
    # every row carries its provenance and the OpenDSS figures of every test day
    assert {"code_hash", "config_hash", "extra_dss_violation_puh", "extra_cost_usd",
            "extra_idle_dss_violation_puh", "extra_lin_error_pu"} <= set(results.columns)
    for name in ("case_study.md", "summary.md", "bands.png", "dispatch.png",
                 "cost_vs_violation.png", "paired_cost_usd_vs_eto.md",
                 "paired_cost_usd_vs_nominal.md", "paired_dss_violation_puh_vs_nominal.md"):
        assert (out / name).stat().st_size > 0, name
    losses = pd.read_csv(out / "losses" / sorted(p.name for p in (out / "losses").iterdir())[0])
    assert {"loss", "cost_usd", "dss_violation_puh", "energy_usd"} <= set(losses.columns)
