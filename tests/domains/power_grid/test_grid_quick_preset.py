"""End to end: ``tbro run power_grid --preset quick`` through the CLI (a few minutes)."""

import math
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

EXPECTED = {"set", "method", "alpha", "mse_usd2_mean", "task_loss_usd_mean", "coverage_mean",
            "savings_usd_mean", "regret_usd_mean", "seeds"}


@pytest.mark.slow
def test_quick_preset_end_to_end(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-c", "import sys; from tbro.cli import main; sys.exit(main())",
           "run", "power_grid", "--preset", "quick", "--out", str(out), "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "prediction MSE" in proc.stdout  # the Table 6 markdown is printed
    table = pd.read_csv(out / "table6.csv")
    assert EXPECTED <= set(table.columns)
    assert set(table["method"]) == {"eto", "nominal", "oracle", "e2e", "e2e_gvm"}
    assert set(table["set"]) == {"box", "picnn"}
    for col in ("mse_usd2_mean", "task_loss_usd_mean", "regret_usd_mean"):
        assert table[col].map(math.isfinite).all(), col
    robust = table["method"].isin(["eto", "e2e", "e2e_gvm"])
    assert (table.loc[robust, "coverage_mean"].between(0, 1)).all()
    oracle = table[table["method"] == "oracle"]
    assert (oracle["regret_usd_mean"].abs() < 1e-6).all()  # the generic oracle = the domain's
    assert np.allclose(oracle["objective_usd_mean"], oracle["task_loss_usd_mean"], rtol=1e-6)
    assert (table["regret_usd_mean"] >= -1e-6).all()  # nothing beats perfect foresight
    for name in ("table6.md", "table6.json", "summary.md", "results.csv", "price_band.png",
                 "dispatch.png", "paired_vs_eto.md", "paired_vs_nominal.md"):
        assert (out / name).stat().st_size > 0, name
    ending = proc.stdout.split(f"tbro: results written to {out}/")[1]  # where the plots are
    assert str(out / "dispatch.png") in ending and str(out / "price_band.png") in ending
    # the experiment-layer refactor left every number of the quick preset unchanged
    from reference_results import assert_matches_reference

    # (the grid's predictors are float32: another CPU's rounding moves q by ~1 ulp = 1.2e-7)
    assert_matches_reference(out / "results.csv", "power_grid_quick_a024563.csv", rtol=1e-5)
