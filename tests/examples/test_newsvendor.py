"""The example Domain runs end to end through the Python API, and a rerun resumes."""

import math

import pandas as pd
from newsvendor import Newsvendor


def test_newsvendor_runs_and_resumes(tmp_path):
    dom = Newsvendor.from_preset("quick", {"n_samples": 300, "epochs": 4, "e2e_epochs": 1,
                                           "sets": ("box", "ellipsoid", "picnn"), "alphas": (0.2,)})
    out = dom.run(tmp_path)
    res = pd.read_csv(tmp_path / "results.csv")
    assert len(res) == 6 and set(res["method"]) == {"eto", "e2e"}
    for col in ("mse", "task_loss", "coverage", "q"):
        assert res[col].map(math.isfinite).all(), col
    assert ((res["coverage"] >= 0) & (res["coverage"] <= 1)).all()
    assert len(out["summary"]) == 6
    mtime = (tmp_path / "results.csv").stat().st_mtime_ns
    dom.run(tmp_path)  # every cell is done: nothing is retrained or rewritten
    assert (tmp_path / "results.csv").stat().st_mtime_ns == mtime
