"""The example Domain runs end to end through the Python API, and a rerun resumes."""

import math
from pathlib import Path

import pandas as pd
from newsvendor import Newsvendor
from reference_results import assert_matches_reference


def test_newsvendor_runs_and_resumes(tmp_path):
    dom = Newsvendor.from_preset("quick", {"n_samples": 300, "epochs": 4, "e2e_epochs": 1,
                                           "sets": ("box", "ellipsoid", "picnn"), "alphas": (0.2,)})
    out = dom.run(tmp_path)
    res = pd.read_csv(tmp_path / "results.csv")
    assert len(res) == 12 and set(res["method"]) == {"eto", "nominal", "oracle", "e2e"}
    robust = res[res["method"].isin(["eto", "e2e"])]
    for col in ("mse", "task_loss", "coverage", "q"):
        assert robust[col].map(math.isfinite).all(), col
    assert ((robust["coverage"] >= 0) & (robust["coverage"] <= 1)).all()
    assert res.loc[~res.index.isin(robust.index), "coverage"].isna().all()  # no set, no coverage
    assert (res.loc[res["method"] == "oracle", "mse"] == 0).all()
    # the box is centred on the point forecast, so its worst case is never below the nominal value
    box = res[res["set"] == "box"].set_index("method")
    assert box.loc["eto", "objective"] >= box.loc["nominal", "objective"] - 1e-6
    assert len(out["summary"]) == 12
    paired = pd.read_csv(tmp_path / "paired_vs_eto.csv")
    assert set(paired["method"]) == {"nominal", "oracle", "e2e"} and (paired["members"] == 60).all()
    mtime = (tmp_path / "results.csv").stat().st_mtime_ns
    dom.run(tmp_path)  # every cell is done: nothing is retrained or rewritten
    assert (tmp_path / "results.csv").stat().st_mtime_ns == mtime


def test_newsvendor_layer_gradients_equal_finite_differences():
    """The example's robust layer (box and PICNN sets): KKT-adjoint gradients = central FD."""
    import pytest
    import torch

    dom = Newsvendor.from_preset("quick", {"n_samples": 300})
    torch.manual_seed(0)
    x = torch.randn(4, 5, dtype=torch.float64)
    y = 3.0 + torch.rand(4, 3, dtype=torch.float64)
    task = dom.task(dom.data(0))
    for kind in ("box", "picnn"):
        pred = dom.make_predictor(kind)
        for p in pred.parameters():
            p.requires_grad_(False)
        e0 = torch.zeros((), dtype=torch.float64)
        dx = torch.randn(4, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

        uset = pred.make_set()

        def loss(e, pred=pred, uset=uset, dx=dx):
            params = pred.set_params(x + e * dx, 2.0)
            res = task.decide(uset, params, x)
            assert bool(res.ok.all())
            return task.task_loss(y, res, x).sum() + res.value.sum()

        e = e0.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(loss(e), [e])
        h = 1e-5
        with torch.no_grad():
            fd = (loss(e0 + h) - loss(e0 - h)) / (2 * h)
        assert abs(float(g)) > 1e-3
        assert float(g) == pytest.approx(float(fd), rel=1e-4), kind



def test_newsvendor_lines_and_quick_preset_unchanged_by_the_refactor(tmp_path):
    src = (Path(__file__).resolve().parents[2] / "examples" / "newsvendor.py").read_text()
    assert len(src.splitlines()) < 60
    Newsvendor.from_preset("quick").run(tmp_path, progress=False, threads=1)
    assert_matches_reference(tmp_path / "results.csv", "newsvendor_quick_a024563.csv")
