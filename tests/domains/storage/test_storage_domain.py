"""StorageDomain end to end (quick preset on a reduced protocol), config errors, determinism."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import tbro
from tbro_domains.storage.domain import StorageConfig, StorageDomain

REPO = Path(__file__).resolve().parents[3]
DATA = REPO / ".." / "shared" / "data" / "pjm" / "storage_data.csv"
needs_data = pytest.mark.skipif(
    not DATA.is_file(),
    reason=f"PJM data not found at {DATA.resolve()} (shared/data/pjm/storage_data.csv)",
)
# The quick preset on fewer days so that the test stays fast; everything else is the preset.
SMALL = {"n_train": 300, "n_val": 60, "n_cal": 100, "test_frac": 0.05, "epochs": 10,
         "bound_check_days": 10, "data_path": str(DATA)}


def test_registered_and_config_errors() -> None:
    assert tbro.get_domain("storage") is StorageDomain
    with pytest.raises(KeyError, match="n_trian"):
        StorageDomain.from_preset("quick", {"n_trian": 5})
    with pytest.raises(ValueError, match="sets"):
        StorageConfig(sets=("box", "sphere"))
    with pytest.raises(ValueError, match="alphas"):
        StorageConfig(alphas=(0.0,))
    with pytest.raises(ValueError, match="price_lower"):
        StorageConfig(price_lower=10.0, price_upper=5.0)
    with pytest.raises(ValueError, match="preset"):
        StorageDomain.from_preset("huge")
    full = StorageDomain.from_preset("full").config
    assert full.seeds == tuple(range(10)) and full.alphas == (0.01, 0.05, 0.1, 0.2)
    assert full.n_train == 1400 and full.n_cal == 351 and set(full.sets) == {
        "box", "ellipsoid", "picnn"}


def test_missing_data_is_a_clear_error(tmp_path: Path) -> None:
    dom = StorageDomain(StorageConfig(data_path=str(tmp_path / "absent.csv")))
    with pytest.raises(FileNotFoundError, match="data_path"):
        dom.data(0)


@needs_data
def test_domain_splits_and_price_round_trip() -> None:
    dom = StorageDomain(StorageConfig(data_path=str(DATA)))
    sp = dom.data(2)
    assert [len(s[0]) for s in (sp.train, sp.val, sp.cal, sp.test)] == [1190, 210, 351, 438]
    assert sp.train[0].shape[1] == 101 and sp.train[1].shape[1] == 24
    raw = dom.raw_data()
    np.testing.assert_allclose(sp.target_map(sp.test[1]).numpy(), raw.Y[-438:], rtol=1e-10)
    assert list(sp.info["test_idx"]) == list(range(raw.n_days - 438, raw.n_days))
    # Standardised with training statistics: the training targets are centred, test ones not.
    assert float(sp.train[1].mean(0).abs().max()) < 1e-10
    assert float(sp.test[1].mean()) < -0.2  # the shift: test prices are lower


@needs_data
def test_shuffled_test_days_fixed_or_drawn_by_the_seed() -> None:
    fixed = StorageDomain(StorageConfig(data_path=str(DATA), shuffle=True))
    assert fixed.data(2).info["test_idx"] == fixed.data(3).info["test_idx"]
    own = StorageDomain.from_preset("quick", {"data_path": str(DATA), "shuffle": True,
                                             "shuffle_test_seed": None})
    t2, t3 = own.data(2).info["test_idx"], own.data(3).info["test_idx"]
    assert len(t2) == len(t3) == 438 and t2 != t3 and t2 != fixed.data(2).info["test_idx"]


@needs_data
def test_quick_preset_end_to_end(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    dom = StorageDomain.from_preset("quick", {**SMALL, "sets": ["box", "picnn"]})
    out = dom.run(tmp_path, progress=False)
    res = pd.read_csv(tmp_path / "results.csv")
    assert len(res) == 10
    assert set(res["method"]) == {"eto", "eto_online", "nominal", "oracle", "e2e"}
    assert set(res["set"]) == {"box", "picnn"} and (res["alpha"] == 0.1).all()
    assert (res["failed"] == 0).all()
    robust = res[res["method"].isin(["eto", "eto_online", "e2e"])]
    assert robust["coverage"].between(0, 1).all() and np.isfinite(robust["q"]).all()
    # the core's generic oracle (nominal problem at the true prices) is the domain's own
    # perfect-foresight LP, and no decision beats it on any test day
    oracle = res[res["method"] == "oracle"]
    assert np.allclose(oracle["task_loss"], oracle["extra_perfect_foresight"], rtol=1e-7)
    assert np.allclose(oracle["objective"], oracle["task_loss"], rtol=1e-6)  # PF value = its cost
    for kind in ("box", "picnn"):
        best = pd.read_csv(tmp_path / "losses" / f"oracle_{kind}_a0.1_seed0.csv")["loss"]
        for method in ("eto", "eto_online", "nominal", "e2e"):
            other = pd.read_csv(tmp_path / "losses" / f"{method}_{kind}_a0.1_seed0.csv")["loss"]
            assert (best <= other + 1e-6).all(), (kind, method)
    # Perfect foresight is the per-day optimum: no dispatch can beat it on average.
    assert (res["task_loss"] >= res["extra_perfect_foresight"] - 1e-6).all()
    assert (res["extra_perfect_foresight"] < 0).all()
    assert res["extra_bound_hit_frac"].between(0, 1).all()
    assert (res.loc[res["set"] == "box", "extra_bound_hit_frac"] == 0).all()
    # validation figures on every row; the E2E row's is the figure its trainer kept the model on
    assert np.isfinite(res["extra_val_task_loss"]).all()
    assert res["extra_val_coverage"].between(0, 1).all()
    assert res["extra_picnn_eps_ratio"].notna().eq(res["set"] == "picnn").all()
    for kind in ("box", "picnn"):
        hist = pd.read_csv(tmp_path / "models" / f"e2e_{kind}_a0.1_seed0_history.csv")
        e2e = res[(res["method"] == "e2e") & (res["set"] == kind)]
        assert e2e["extra_val_task_loss"].iloc[0] == pytest.approx(hist["val"].min(), rel=1e-9)
    for name in ("summary.md", "storage_summary.md", "storage_summary.csv",
                 "task_loss_vs_alpha.png", "coverage_vs_alpha.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert "picnn" in (tmp_path / "storage_summary.md").read_text()
    assert len(out["summary"]) == 10
    # A rerun finds every cell done and changes nothing.
    dom.run(tmp_path, progress=False)
    again = pd.read_csv(tmp_path / "results.csv")
    pd.testing.assert_frame_equal(res, again)


@needs_data
def test_same_seed_same_numbers(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    cfg = {**SMALL, "sets": ["box"], "methods": ["eto"], "epochs": 5}
    rows = []
    for sub in ("a", "b"):
        StorageDomain.from_preset("quick", cfg).run(tmp_path / sub, progress=False)
        rows.append(pd.read_csv(tmp_path / sub / "results.csv"))
    for col in ("task_loss", "coverage", "mse", "q"):
        assert rows[0][col].iloc[0] == rows[1][col].iloc[0]
    assert math.isfinite(rows[0]["task_loss"].iloc[0])


@needs_data
@pytest.mark.slow
def test_quick_preset_unchanged_by_the_refactor(tmp_path: Path) -> None:
    from reference_results import assert_matches_reference

    torch.set_num_threads(1)
    StorageDomain.from_preset("quick", {"data_path": str(DATA)}).run(tmp_path, progress=False)
    assert_matches_reference(tmp_path / "results.csv", "storage_quick_a024563.csv")


@needs_data
def test_quantile_band_box_runs_at_two_levels_from_one_eto_model(tmp_path: Path) -> None:
    """``box_cqr``: one ETO model learns a band per level; each α's cell calibrates its own band,
    so the lower α gets the wider set, and coverage is reported per level."""
    torch.set_num_threads(1)
    cfg = {**SMALL, "sets": ["box_cqr"], "methods": ["eto", "nominal"], "alphas": [0.05, 0.2],
           "epochs": 5}
    StorageDomain.from_preset("quick", cfg).run(tmp_path, progress=False)
    res = pd.read_csv(tmp_path / "results.csv")
    eto = res[res["method"] == "eto"].set_index("alpha")
    assert set(eto.index) == {0.05, 0.2} and (eto["failed"] == 0).all()
    assert eto["coverage"].between(0, 1).all() and np.isfinite(eto["task_loss"]).all()
    assert eto.loc[0.05, "coverage"] >= eto.loc[0.2, "coverage"]
    nominal = res[res["method"] == "nominal"]
    assert nominal["task_loss"].nunique() == 1  # the point forecast (median) is level-free


@needs_data
def test_quantile_band_model_does_not_depend_on_the_runs_alpha_grid(tmp_path: Path) -> None:
    """The bug: the band had one level per α of the run, so a second command with other α in
    the same run folder could not load the cached ETO model (size mismatch). Now the levels are
    ``cqr_levels``: the second command reuses the model and matches a fresh run; an α outside
    the levels is refused, naming the key."""
    torch.set_num_threads(1)
    cfg = {**SMALL, "sets": ["box_cqr"], "methods": ["eto"], "epochs": 3}
    StorageDomain.from_preset("quick", {**cfg, "alphas": [0.2]}).run(tmp_path / "a",
                                                                    progress=False)
    StorageDomain.from_preset("quick", {**cfg, "alphas": [0.2, 0.05]}).run(tmp_path / "a",
                                                                          progress=False)
    StorageDomain.from_preset("quick", {**cfg, "alphas": [0.2, 0.05]}).run(tmp_path / "b",
                                                                          progress=False)
    ra = pd.read_csv(tmp_path / "a" / "results.csv").set_index("alpha")
    rb = pd.read_csv(tmp_path / "b" / "results.csv").set_index("alpha")
    assert (ra["failed"] == 0).all() and sorted(ra.index) == [0.05, 0.2]
    for col in ("task_loss", "coverage", "q"):
        assert np.allclose(ra.loc[[0.05, 0.2], col], rb.loc[[0.05, 0.2], col])
    with pytest.raises(ValueError, match="cqr_levels"):
        StorageDomain.from_preset("quick", {**cfg, "alphas": [0.3]})


@needs_data
def test_validation_metrics_read_only_validation_and_calibration_days() -> None:
    """``validation_metrics``: the robust decisions' task loss and coverage on ``splits.val``
    over the set calibrated on ``splits.cal`` and the PICNN's ε ratio on ``splits.cal``; the test
    split does not enter (replacing it changes nothing)."""
    torch.set_num_threads(1)
    dom = StorageDomain.from_preset("quick", {**SMALL, "picnn_hidden": 8, "picnn_eps": 0.01})
    splits = dom.data(0)
    torch.manual_seed(0)
    model = dom.make_predictor("picnn", splits)
    tbro.ETOTrainer(dom.train_config("eto", 0, 0.1), progress=False).fit(model, splits,
                                                                         stop_after=2)
    task = dom.task(splits)
    vm = dom.validation_metrics("picnn", model, splits, 0.1, task)
    assert set(vm) == {"val_task_loss", "val_coverage", "val_q", "picnn_eps_ratio"}
    ref = tbro.evaluate(model, task, splits, 0.1, split="val")
    assert vm["val_task_loss"] == ref["task_loss"] and vm["val_coverage"] == ref["coverage"]
    assert vm["val_q"] == ref["q"] and math.isfinite(vm["val_task_loss"])
    assert vm["picnn_eps_ratio"] == model.eps_ratio(*splits.cal) > 0
    other = dataclasses.replace(splits, test=(splits.test[0][:5] * 0.5, splits.test[1][:5] + 3))
    assert dom.validation_metrics("picnn", model, other, 0.1, task) == vm
    box = dom.validation_metrics("box", dom.make_predictor("box", splits), splits, 0.1,
                                 dom.task(splits))
    assert set(box) == {"val_task_loss", "val_coverage", "val_q"}


def test_coverage_plot_only_for_methods_with_a_set(tmp_path: Path) -> None:
    from tbro_domains.storage.domain import plot_coverage_vs_alpha, summarize_storage

    base = {"set": "box", "seed": 0, "task_loss": -20.0, "extra_perfect_foresight": -30.0,
            "mse": 1.0, "extra_price_rmse": 1.0, "extra_q_guard_frac": 0.0,
            "extra_bound_hit_frac": 0.0}
    no_set = pd.DataFrame([{**base, "method": m, "alpha": a, "coverage": math.nan}
                           for m in ("nominal", "oracle") for a in (0.1, 0.2)])
    assert not plot_coverage_vs_alpha(summarize_storage(no_set), tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()
    with_set = pd.concat([no_set, pd.DataFrame(
        [{**base, "method": m, "alpha": a, "coverage": 1 - a}
         for m in ("eto", "eto_online") for a in (0.1, 0.2)])])
    assert plot_coverage_vs_alpha(summarize_storage(with_set), tmp_path / "cov.png")
    assert (tmp_path / "cov.png").stat().st_size > 0
