"""The experiment runner and its executors: the same rows whichever executor ran a cell, a
killed worker loses only its cell, a rerun completes the grid with no cell missing or twice."""

import importlib.util
import math
import operator
import os
from pathlib import Path

import pandas as pd
import pytest
from newsvendor import Newsvendor

import tbro
from tbro.executors import InlineExecutor, ProcessExecutor, make_executor
from tbro.experiment import Cell, grid

HERE = Path(__file__).resolve().parent
SMALL = {"n_samples": 300, "epochs": 3, "e2e_epochs": 1, "sets": ("box", "ellipsoid"),
         "alphas": (0.1, 0.2), "methods": ("eto", "e2e")}
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                               reason="ray is not installed (pip install 'tbro[ray]')")


def _run(tmp_path, name, executor, workers=1, domain=Newsvendor, **over):
    out = tmp_path / name
    domain.from_preset("quick", {**SMALL, **over}).run(out, progress=False, executor=executor,
                                                       workers=workers, threads=1)
    return out


def test_grid_is_in_table_order():
    cfg = Newsvendor.from_preset("quick", {**SMALL, "seeds": (3, 1)}).config
    cells = grid(cfg)
    assert len(cells) == 2 * 2 * 2 * 2 and len(set(cells)) == len(cells)
    assert cells[0] == Cell(3, "box", "eto", 0.1) and cells[1] == Cell(3, "box", "e2e", 0.1)
    assert cells[-1] == Cell(1, "ellipsoid", "e2e", 0.2)


@pytest.mark.slow
def test_inline_process_and_ray_give_identical_rows(tmp_path):
    ref = (_run(tmp_path, "inline", "inline") / "results.csv").read_text()
    assert len(pd.read_csv(tmp_path / "inline" / "results.csv")) == 8
    proc = (_run(tmp_path, "process", "process", workers=2) / "results.csv").read_text()
    assert proc == ref
    t = pd.read_csv(tmp_path / "process" / "timings.csv")
    assert set(t["executor"]) == {"process"} and t["pid"].nunique() == 2  # both workers ran
    if importlib.util.find_spec("ray") is not None:
        ray_rows = (_run(tmp_path, "ray", "ray", workers=2) / "results.csv").read_text()
        assert ray_rows == ref


@pytest.mark.slow
def test_killed_worker_loses_only_its_cell_and_a_rerun_completes(tmp_path):
    cls = tbro.get_domain(f"{HERE / 'data' / 'killable_newsvendor.py'}:KillableNewsvendor")
    marker = tmp_path / "kill-me"
    marker.touch()
    over = {"kill_marker": str(marker), "kill_set": "box", "kill_alpha": 0.2}
    with pytest.raises(tbro.IncompleteGridError) as info:
        _run(tmp_path, "run", "process", workers=2, domain=cls, **over)
    # exactly the cells that ran in the killed worker are lost (the first box/0.2 cell to reach
    # the hook); every other cell finished and was written
    lost = set(info.value.failures)
    assert len(lost) == 1 and "box" in next(iter(lost)) and "a0.2" in next(iter(lost))
    assert "died" in next(iter(info.value.failures.values()))
    rows = pd.read_csv(tmp_path / "run" / "results.csv")
    assert len(rows) == 7
    assert not marker.exists()
    _run(tmp_path, "run", "process", workers=2, domain=cls, **over)  # the rerun completes it
    rows = pd.read_csv(tmp_path / "run" / "results.csv")
    keys = list(zip(rows["seed"], rows["set"], rows["method"], rows["alpha"], strict=True))
    assert len(keys) == 8 and len(set(keys)) == 8
    assert keys == [(c.seed, c.set, c.method, c.alpha) for c in grid(cls.from_preset(
        "quick", {**SMALL, **over}).config)]
    # and the rows are those of an uninterrupted in-process run
    ref = pd.read_csv(_run(tmp_path, "ref", "inline", domain=cls, **over) / "results.csv")
    metrics = ["mse", "task_loss", "coverage", "q"]
    pd.testing.assert_frame_equal(rows[metrics], ref[metrics])


def test_a_failing_job_is_reported_and_the_rest_is_written(tmp_path):
    """A domain whose ETO job raises for one set kind: that kind's cells are failures (with the
    traceback in failures.json), the other kind's rows are written."""
    class Broken(Newsvendor):
        def make_predictor(self, set_kind, splits=None):
            if set_kind == "ellipsoid":
                raise RuntimeError("no ellipsoids today")
            return super().make_predictor(set_kind, splits)

    with pytest.raises(tbro.IncompleteGridError, match="ellipsoid") as info:
        _run(tmp_path, "run", "inline", domain=Broken)
    assert "no ellipsoids today" in info.value.failures["eto seed0/ellipsoid"]
    rows = pd.read_csv(tmp_path / "run" / "results.csv")
    assert set(rows["set"]) == {"box"} and len(rows) == 4
    assert (tmp_path / "run" / "failures.json").exists()


def test_executors_report_results_errors_and_dead_workers():
    ex = InlineExecutor()
    ex.submit("a", operator.add, 1, 2)
    ex.submit("b", math.sqrt, -1.0)
    done = {d.key: d for d in ex.wait() + ex.wait()}
    assert done["a"].result == 3 and done["a"].ok
    assert not done["b"].ok and "math domain error" in done["b"].error
    assert ex.wait() == [] and ex.pending == 0
    with ProcessExecutor(2) as px:
        px.submit("add", operator.add, 2, 3)
        px.submit("die", os._exit, 3)  # the worker process exits mid-job
        px.submit("after", operator.mul, 4, 5)
        done = {}
        while px.pending:
            done.update({d.key: d for d in px.wait()})
    assert done["add"].result == 5 and done["after"].result == 20
    assert not done["die"].ok and "exit code 3" in done["die"].error


def test_executor_arguments_are_checked():
    with pytest.raises(ValueError, match="executor"):
        make_executor("threads")
    with pytest.raises(ValueError, match="workers"):
        make_executor("process", workers=0)
    with pytest.raises(ValueError, match="address"):
        make_executor("process", workers=2, address="ray://x:10001")


@needs_ray
@pytest.mark.slow
def test_ray_executor_reports_a_crashed_worker():
    ex = make_executor("ray", workers=1)
    try:
        ex.submit("die", os._exit, 1)
        ex.submit("add", operator.add, 1, 1)
        done = {}
        while ex.pending:
            done.update({d.key: d for d in ex.wait()})
    finally:
        ex.close()
    assert done["add"].result == 2
    assert not done["die"].ok


def test_a_run_folder_refuses_other_settings_but_grows_its_grid(tmp_path):
    over = {**SMALL, "sets": ("box",), "alphas": (0.1,), "methods": ("eto",)}
    Newsvendor.from_preset("quick", over).run(tmp_path, progress=False)
    # more cells with the same settings reuse the models: fine
    Newsvendor.from_preset("quick", {**over, "methods": ("eto", "nominal")}).run(
        tmp_path, progress=False)
    assert len(pd.read_csv(tmp_path / "results.csv")) == 2
    # other training settings would silently reuse models trained differently: refused
    with pytest.raises(ValueError, match="epochs"):
        Newsvendor.from_preset("quick", {**over, "epochs": 4}).run(tmp_path, progress=False)


def test_e2e_candidates_are_selected_on_validation(tmp_path):
    over = {**SMALL, "sets": ("box",), "alphas": (0.2,), "methods": ("eto", "e2e"),
            "e2e_lrs": (1e-3, 5.0), "e2e_w_preds": (0.0, 0.8), "e2e_epochs": 2, "q_penalty": 0.01}
    Newsvendor.from_preset("quick", over).run(tmp_path, progress=False)
    row = pd.read_csv(tmp_path / "results.csv").set_index("method").loc["e2e"]
    assert row["candidates"] == 4
    vals = {}
    for i, (lr, w) in enumerate([(1e-3, 0.0), (1e-3, 0.8), (5.0, 0.0), (5.0, 0.8)]):
        h = pd.read_csv(tmp_path / "models" / f"e2e_box_a0.2_seed0_c{i}_history.csv")
        vals[(lr, w)] = h["val"].min()
        assert h["epoch"].iloc[0] == -1  # the ETO start is a candidate in every run
    best = min(vals, key=lambda k: (vals[k], list(vals).index(k)))
    assert (row["extra_selected_lr"], row["extra_selected_w_pred"]) == best
    assert row["val_task_loss"] == pytest.approx(vals[best])
    with pytest.raises(ValueError, match="e2e_w_preds"):
        tbro.SupervisedConfig(e2e_w_preds=(1.5,))


def test_online_e2e_shares_the_e2e_model_and_waits_for_it(tmp_path, monkeypatch):
    """``e2e_online`` is the ``e2e`` model (trained once, by the ``e2e`` cell, even when listed
    first) decided with online recalibration; its row is that evaluation."""
    import tbro.experiment as experiment
    from tbro.training.trainers import evaluate_with_losses

    calls = []
    real = experiment._train_e2e

    def spy(eto, task, splits, cfg, models, stem, progress, desc):
        calls.append((stem, (models / f"{stem}.pt").exists(), desc))
        return real(eto, task, splits, cfg, models, stem, progress, desc)

    monkeypatch.setattr(experiment, "_train_e2e", spy)
    over = {"sets": ("box",), "alphas": (0.2,), "methods": ("eto", "e2e_online", "e2e"),
            "e2e_epochs": 2}
    out = _run(tmp_path, "run", "inline", **over)
    assert [c[:2] for c in calls] == [("e2e_box_a0.2_seed0", False), ("e2e_box_a0.2_seed0", True)]
    assert calls[0][2].startswith("e2e box")  # the e2e cell trained it, the online one loaded it
    jobs = list(pd.read_csv(out / "timings.csv")["job"])
    assert jobs.index("seed0/box/e2e/a0.2") < jobs.index("seed0/box/e2e_online/a0.2")
    assert not list((out / "models").glob("e2e_online*"))
    rows = pd.read_csv(out / "results.csv").set_index("method")
    dom = Newsvendor.from_preset("quick", {**SMALL, **over})
    splits = dom.data(0)
    model = experiment._load(dom.make_predictor("box", splits),
                             out / "models" / "e2e_box_a0.2_seed0.pt")
    online = {"gamma": dom.config.online_gamma, "window": dom.config.online_window}
    m, _ = evaluate_with_losses(model, dom.task(splits), splits, 0.2, decision="online",
                                online=online)
    assert rows.loc["e2e_online", "task_loss"] == pytest.approx(m["task_loss"], rel=1e-12)
    assert rows.loc["e2e_online", "coverage"] == pytest.approx(m["coverage"], abs=1e-12)
    m_split, _ = evaluate_with_losses(model, dom.task(splits), splits, 0.2)
    assert rows.loc["e2e", "task_loss"] == pytest.approx(m_split["task_loss"], rel=1e-12)


def test_online_e2e_fails_with_the_cell_training_its_model(tmp_path):
    class NoE2E(Newsvendor):
        def e2e_candidates(self, method, seed, alpha):
            raise RuntimeError("no E2E today")

    over = {"sets": ("box",), "alphas": (0.2,), "methods": ("eto", "e2e", "e2e_online")}
    with pytest.raises(tbro.IncompleteGridError) as info:
        _run(tmp_path, "run", "inline", domain=NoE2E, **over)
    assert "no E2E today" in info.value.failures["seed0/box/e2e/a0.2"]
    assert "seed0/box/e2e/a0.2" in info.value.failures["seed0/box/e2e_online/a0.2"]
    assert list(pd.read_csv(tmp_path / "run" / "results.csv")["method"]) == ["eto"]


def test_method_decision_and_trained_method():
    from tbro.domain import METHODS, method_decision, trained_method

    assert method_decision("e2e_online") == "online" and trained_method("e2e_online") == "e2e"
    assert method_decision("e2e_gvm_online") == "online"
    assert trained_method("e2e_gvm_online") == "e2e_gvm"
    assert method_decision("e2e") == "robust" and trained_method("e2e") == "e2e"
    assert method_decision("eto_online") == "online" and trained_method("eto_online") == "eto"
    assert method_decision("nominal") == "nominal" and METHODS["e2e_online"] == "weighted"
    with pytest.raises(ValueError, match="method"):
        method_decision("e2e_offline")
