"""Trainers: E2E improves the task loss it optimises, and resume reproduces the same run."""

import copy
import dataclasses
import math

import pytest
import torch
from newsvendor import Newsvendor

import tbro
from tbro import E2ETrainer, ETOTrainer, TrainConfig, evaluate
from tbro.training import validation_halves


@pytest.fixture(scope="module")
def setup():
    dom = Newsvendor(tbro.from_dict(Newsvendor.Config, {"n_samples": 400}))
    splits = dom.data(0)
    torch.manual_seed(0)
    model = dom.make_predictor("box")
    ETOTrainer(TrainConfig(epochs=20, lr=3e-3), progress=False).fit(model, splits)
    return dom, splits, model


def _params(m):
    return torch.cat([p.detach().reshape(-1) for p in m.parameters()])


def test_eto_reduces_prediction_loss(setup):
    dom, splits, _ = setup
    torch.manual_seed(1)
    m = dom.make_predictor("box")
    before = float(m.pred_loss(*splits.val).detach())
    hist = ETOTrainer(TrainConfig(epochs=5, lr=3e-3), progress=False).fit(m, splits)
    assert hist[-1]["best_val"] < before


def test_e2e_resume_matches_uninterrupted_run(setup, tmp_path):
    dom, splits, eto = setup
    cfg = TrainConfig(epochs=3, lr=1e-3, alpha=0.2, seed=5, batch_size=64, patience=10)
    straight = copy.deepcopy(eto)
    E2ETrainer(dom.task(splits), cfg, progress=False).fit(straight, splits)
    resumed = copy.deepcopy(eto)
    ck = tmp_path / "e2e.ckpt"
    E2ETrainer(dom.task(splits), cfg, checkpoint=ck, progress=False).fit(resumed, splits, stop_after=1)
    assert ck.exists()
    interrupted = _params(resumed)
    fresh = copy.deepcopy(eto)  # a new process: model re-created, state comes from the checkpoint
    hist = E2ETrainer(dom.task(splits), cfg, checkpoint=ck, progress=False).fit(fresh, splits)
    assert [h["epoch"] for h in hist] == [-1, 0, 1, 2]  # -1: the starting model, validated
    assert torch.equal(_params(fresh), _params(straight))
    assert not torch.equal(interrupted, _params(straight))
    task = dom.task(splits)
    m1 = evaluate(fresh, task, splits, 0.2)
    m2 = evaluate(straight, task, splits, 0.2)
    assert m1 == m2


def test_e2e_task_gradient_reaches_the_predictor(setup):
    dom, splits, eto = setup
    model = copy.deepcopy(eto)
    X, Y = splits.train
    q = tbro.conformal_quantile(model.score(X[:40], Y[:40]), 0.2)
    task = dom.task(splits)
    res = task.decide(model.make_set(), model.set_params(X[40:60], q), X[40:60])
    loss = task.task_loss(Y[40:60], res, X[40:60]).mean()
    loss.backward()
    grads = [p.grad for p in model.radius.parameters()]
    assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0


def test_e2e_trainer_needs_a_decision_task():
    with pytest.raises(TypeError, match="task"):
        E2ETrainer(object(), TrainConfig())


def test_bad_train_config():
    with pytest.raises(ValueError, match="alpha"):
        TrainConfig(alpha=1.0)
    with pytest.raises(ValueError, match="aggregator"):
        TrainConfig(aggregator="mean")
    with pytest.raises(ValueError, match="epochs"):
        TrainConfig(epochs=0)


def test_baseline_decisions_and_online_calibration(setup):
    from tbro.training.trainers import evaluate_with_losses

    dom, splits, model = setup
    task = dom.task(splits)
    robust, l_rob = evaluate_with_losses(model, task, splits, 0.2)
    assert robust == evaluate(model, task, splits, 0.2)
    oracle, l_or = evaluate_with_losses(None, task, splits, 0.2, decision="oracle")
    nominal, l_nom = evaluate_with_losses(model, task, splits, 0.2, decision="nominal")
    assert oracle["mse"] == 0 and math.isnan(nominal["coverage"])
    assert float(l_nom.mean()) == pytest.approx(nominal["task_loss"])
    # per-member thresholds: equal thresholds give the scalar-q decisions exactly
    X = splits.test[0][:5]
    c1, r1 = model.set_params(X, 1.3)
    c2, r2 = model.set_params(X, torch.full((5,), 1.3, dtype=torch.float64))
    assert torch.equal(c1, c2) and torch.allclose(r1, r2)
    online, l_on = evaluate_with_losses(model, task, splits, 0.2, decision="online",
                                        online={"gamma": 0.01, "window": 0})
    assert abs(online["coverage"] - 0.8) < 0.1 and torch.isfinite(l_on).all()
    with pytest.raises(ValueError, match="decision"):
        evaluate_with_losses(model, task, splits, 0.2, decision="magic")


def test_best_on_validation_includes_the_starting_model(setup):
    """A fine-tune that only makes validation worse (a huge learning rate) returns its start."""
    dom, splits, eto = setup
    start = copy.deepcopy(eto)
    cfg = TrainConfig(epochs=2, lr=5.0, alpha=0.2, seed=0, patience=5)
    hist = E2ETrainer(dom.task(splits), cfg, progress=False).fit(start, splits)
    assert hist[0]["epoch"] == -1
    assert all(h["val"] > hist[0]["val"] for h in hist[1:])
    assert torch.equal(_params(start), _params(eto))
    # without keep_start the damaged model is returned
    worse = copy.deepcopy(eto)
    cfg2 = TrainConfig(epochs=2, lr=5.0, alpha=0.2, seed=0, patience=5, keep_start=False)
    E2ETrainer(dom.task(splits), cfg2, progress=False).fit(worse, splits)
    assert not torch.equal(_params(worse), _params(eto))


def test_stop_after_restores_the_best_state(setup, tmp_path):
    dom, splits, eto = setup
    cfg = TrainConfig(epochs=4, lr=1e-3, alpha=0.2, seed=2, patience=10)
    m = copy.deepcopy(eto)
    hist = E2ETrainer(dom.task(splits), cfg, checkpoint=tmp_path / "c.ckpt",
                      progress=False).fit(m, splits, stop_after=2)
    best = min(hist, key=lambda h: h["val"])
    task = dom.task(splits)
    val = evaluate(m, task, splits, 0.2, split="val", batch_size=128)["task_loss"]
    assert val == pytest.approx(best["val"], rel=1e-9)


def _with_cal(splits, scale):
    """``splits`` with the calibration targets scaled (a different calibration split)."""
    Xc, Yc = splits.cal
    return dataclasses.replace(splits, cal=(Xc, Yc * scale))


def test_select_q_val_split_never_reads_the_calibration_split(setup):
    dom, splits, eto = setup
    task = dom.task(splits)
    other = _with_cal(splits, 3.0)  # another calibration split: other scores, another q
    for select_q, same in (("val_split", True), ("cal", False)):
        tr = E2ETrainer(task, TrainConfig(alpha=0.2, select_q=select_q), progress=False)
        a, b = tr._val_metric(eto, splits), tr._val_metric(eto, other)
        assert math.isfinite(a) and math.isfinite(b)
        assert (a == b) is same, (select_q, a, b)


def test_validation_halves_partition_the_validation_split(setup):
    _, splits, _ = setup
    halves = validation_halves(splits, 0.2)
    Xv, _ = splits.val
    got = torch.cat([halves.cal[0], halves.val[0]])
    assert len(halves.cal[0]) == len(Xv) // 2 and len(got) == len(Xv)
    # the same rows, each once: sort both by their first feature columns
    key = lambda X: sorted(map(tuple, X.tolist()))  # noqa: E731
    assert key(got) == key(Xv)
    assert torch.equal(halves.test[0], splits.test[0]) and torch.equal(halves.train[0], splits.train[0])
    again = validation_halves(splits, 0.2)
    assert torch.equal(again.cal[0], halves.cal[0])  # a fixed permutation


def test_select_q_val_split_refuses_a_too_small_validation_half(setup):
    _, splits, _ = setup
    Xv, Yv = splits.val
    tiny = dataclasses.replace(splits, val=(Xv[:10], Yv[:10]))
    with pytest.raises(ValueError, match="select_q='val_split'"):
        validation_halves(tiny, 0.05)  # 5 members cannot give a 0.95 quantile
    with pytest.raises(ValueError, match="select_q"):
        TrainConfig(select_q="test")


def test_domain_passes_e2e_select_q(setup):
    dom, _, _ = setup
    d = Newsvendor(tbro.from_dict(Newsvendor.Config, {"n_samples": 400,
                                                      "e2e_select_q": "val_split"}))
    assert d.train_config("e2e", 0, 0.1).select_q == "val_split"
    assert dom.train_config("e2e", 0, 0.1).select_q == "cal"
    with pytest.raises(ValueError, match="e2e_select_q"):
        tbro.from_dict(Newsvendor.Config, {"e2e_select_q": "test"})
