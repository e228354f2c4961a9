"""PowerGridDomain: config validation, decide / task loss contracts, PICNN robust value."""

import cvxpy as cp
import numpy as np
import pytest
import torch

import tbro
from tbro_domains.power_grid.domain import PowerGridConfig, PowerGridDomain

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def domain():
    d = PowerGridDomain.from_preset("quick", {"n_days": 60})
    d.data(0)
    return d


def test_config_rejects_unknown_and_bad_keys():
    with pytest.raises(KeyError, match="not_a_key"):
        PowerGridDomain.from_preset("quick", {"not_a_key": 1})
    with pytest.raises(ValueError, match="sets"):
        PowerGridConfig(sets=("ellipsoid",))
    with pytest.raises(ValueError, match="horizon"):
        PowerGridConfig(horizon=0)
    with pytest.raises(ValueError, match="task_scale"):
        PowerGridConfig(task_scale=0.0)


def test_data_splits_are_chronological_and_standardised(domain):
    sp = domain.data(0)
    o = domain.origins
    assert o["train"].max() < o["cal"].min() < o["val"].min() < o["test"].min()
    Y = sp.train[1]
    assert abs(float(Y.mean())) < 1e-4 and abs(float(Y.std()) - 1) < 1e-2
    assert torch.equal(domain.data(0).test[0], sp.test[0])


def test_box_decision_is_feasible_and_task_loss_is_its_cost(domain):
    sp = domain.data(0)
    y = sp.test[1][:3]
    center = y + 0.1 * torch.randn(3, 24, generator=torch.Generator().manual_seed(0))
    radius = torch.full((3, 24), 0.5)
    res = domain.decide("box", (center, radius), sp.test[0][:3])
    assert bool(res.ok.all())
    m = domain.model
    p_ch, p_dis = m.powers(*res.solution)
    for b in range(3):
        viol = m.check(p_ch[b].numpy(), p_dis[b].numpy())
        assert max(viol.values()) < 1e-5, viol
    loss = domain.task_loss(y, res)
    prices = domain.to_price(y.double()).numpy()
    p0 = m.substation_import(p_ch, p_dis).numpy()
    reg = m.reg * ((p_ch**2).sum((1, 2)) + (p_dis**2).sum((1, 2))).numpy()
    manual = (prices * p0).sum(1) + reg
    assert np.allclose(loss.numpy() * domain.config.task_scale, manual, rtol=1e-8)
    # the robust value ($) is an upper bound on the cost under any price inside the box
    assert np.all(res.value.numpy() * m.obj_scale >= manual - 1e-3)


def test_wider_box_costs_more_in_the_worst_case(domain):
    c = domain.data(0).test[1][:1]
    vals = [float(domain.decide("box", (c, torch.full((1, 24), r))).value[0]) for r in (0, 0.5, 1)]
    assert vals[0] < vals[1] < vals[2]


def test_picnn_robust_value_equals_inner_max(domain):
    torch.manual_seed(0)
    pred = domain.make_predictor("picnn")
    x = domain.data(0).test[0][:1]
    with torch.no_grad():
        A, b = pred.set_params(x, torch.tensor(0.8))
    res = domain.decide("picnn", (A, b), x)
    assert bool(res.ok.all())
    m = domain.model
    p_ch, p_dis = m.powers(*(s.detach() for s in res.solution))
    p0 = m.substation_import(p_ch, p_dis)[0].numpy()
    reg = m.reg * float((p_ch**2).sum() + (p_dis**2).sum())
    uset = pred.make_set()
    u = cp.Variable(24)
    inner = cp.Problem(
        cp.Maximize((m.price_mean + m.price_scale * u) @ p0),
        uset.primal_constraints(u, A[0].double().numpy(), b[0].double().numpy()),
    )
    inner.solve(solver=cp.CLARABEL)
    assert inner.status == "optimal"
    assert np.isclose(float(res.value[0]) * m.obj_scale, inner.value + reg, rtol=1e-4)


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ((torch.zeros(1, 24), -torch.ones(1, 24)), "radius"),
        ((torch.full((1, 24), float("nan")), torch.ones(1, 24)), "center"),
        ((torch.zeros(1, 12), torch.ones(1, 12)), "shape"),
        ((torch.zeros(1, 24),), "set_params"),
    ],
)
def test_decide_rejects_bad_sets(domain, params, name):
    with pytest.raises(ValueError, match=name):
        domain.decide("box", params)


def test_task_loss_rejects_bad_prices(domain):
    res = domain.decide("box", (torch.zeros(1, 24), torch.ones(1, 24)))
    with pytest.raises(ValueError, match="y"):
        domain.task_loss(torch.full((1, 24), float("nan")), res)
    with pytest.raises(ValueError, match="horizon"):
        domain.task_loss(torch.zeros(1, 23), res)
    with pytest.raises(ValueError, match="set_kind"):
        domain.make_predictor("ellipsoid")


def test_predictors_are_tbro_set_predictors(domain):
    for kind, cls in (("box", tbro.BoxPredictor), ("picnn", tbro.PICNNPredictor)):
        pred = domain.make_predictor(kind)
        assert isinstance(pred, cls)
        x = domain.data(0).train[0][:4]
        assert pred.point(x).shape == (4, 24)


def test_feeder_json_replaces_the_default(tmp_path):
    import dataclasses

    from tbro_domains.power_grid.feeder import default_feeder

    f = default_feeder()
    bats = tuple(dataclasses.replace(b, p_max=0.05) for b in f.batteries[:2])
    path = tmp_path / "feeder.json"
    dataclasses.replace(f, batteries=bats).to_json(path)
    d = PowerGridDomain.from_preset("quick", {"n_days": 60, "feeder_json": str(path)})
    d.data(0)
    assert d.model.n_batteries == 2 and np.allclose(d.model.p_max, 0.05)
