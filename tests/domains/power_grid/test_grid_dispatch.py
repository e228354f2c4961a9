"""The dispatch problem: limits, the box counterpart against the inner max, gradients."""

import dataclasses

import cvxpy as cp
import numpy as np
import pytest
import torch

import tbro
from tbro_domains.power_grid.dispatch import DispatchModel
from tbro_domains.power_grid.feeder import default_feeder

torch.set_num_threads(1)
MU, SIGMA = 50.0, 17.0


def _hours():
    return np.arange(24)


def _price_pattern():
    h = _hours()
    return 1.5 * np.exp(-0.5 * ((h - 19) / 2.0) ** 2) - 1.0 * np.exp(-0.5 * ((h - 3) / 2.5) ** 2)


def _solve_box(model, center, radius):
    prob, c, rho, dp = model.build_box_counterpart()
    c.value, rho.value = center, radius
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == "optimal"
    return prob, dp


@pytest.mark.parametrize("tight", [False, True])
def test_dispatch_respects_every_limit(tight):
    f = default_feeder()
    if tight:  # tighter voltage window: the voltage rows must bind and still hold
        f = dataclasses.replace(f, v_min=0.962)
    m = DispatchModel(f, price_mean=MU, price_scale=SIGMA)
    u = _price_pattern()
    u[19] = -3.0  # a price dip at the evening peak tempts the batteries to charge at peak load
    prob, dp = _solve_box(m, u, 0.3 * np.ones(24))
    p_ch, p_dis = dp.p_ch.value, dp.p_dis.value
    viol = m.check(p_ch, p_dis)
    assert max(viol.values()) < 1e-6, viol
    soc = m.soc(p_ch, p_dis)
    assert np.allclose(soc[:, -1], m.e0, atol=1e-6)
    assert soc.min() >= m.e_min.min() - 1e-6 and soc.max() <= m.e_max.max() + 1e-6
    w = m.voltages_sq(p_ch, p_dis)
    assert w.min() >= 0.962**2 - 1e-6 if tight else w.min() >= 0.95**2 - 1e-6
    if tight:
        # the constraint is active: dropping the voltage rows gives a different (cheaper) dispatch
        assert dp.n_voltage_rows > 0
        assert np.isclose(w.min(), 0.962**2, atol=1e-5)
        free = DispatchModel(dataclasses.replace(f, v_min=0.5), price_mean=MU, price_scale=SIGMA)
        prob_free, _ = _solve_box(free, u, 0.3 * np.ones(24))
        assert prob_free.value < prob.value - 1e-3
    # batteries really are used (arbitrage), not idle
    assert p_dis.max() > 0.05 and p_ch.max() > 0.05


def test_pruned_voltage_rows_are_redundant():
    f = dataclasses.replace(default_feeder(), v_min=0.962)
    m = DispatchModel(f, price_mean=MU, price_scale=SIGMA)
    full = m.build(prune=False)
    pruned = m.build(prune=True)
    assert pruned.n_voltage_rows < full.n_voltage_rows
    rng = np.random.default_rng(3)
    for _ in range(3):
        u = _price_pattern() + 0.5 * rng.normal(size=24)
        vals = []
        for dp in (full, pruned):
            dp.price.value = u
            dp.problem.solve(solver=cp.CLARABEL)
            vals.append(dp.problem.value)
        assert np.isclose(vals[0], vals[1], rtol=1e-6, atol=1e-4)


def test_box_counterpart_equals_inner_max():
    """Hand-written c^T z + rho^T |z| equals max_{u in box} of the nominal objective, solved directly;
    and tbro's automatic counterpart has the same optimal value."""
    m = DispatchModel(default_feeder(), price_mean=MU, price_scale=SIGMA)
    rng = np.random.default_rng(1)
    center = _price_pattern() + 0.2 * rng.normal(size=24)
    radius = np.abs(0.5 + 0.3 * rng.normal(size=24))
    prob, dp = _solve_box(m, center, radius)
    p0 = dp.p0.value
    # inner max over the box for the fixed dispatch: an LP in u
    u = cp.Variable(24)
    reg = m.reg * (np.sum(dp.p_ch.value**2) + np.sum(dp.p_dis.value**2))
    inner = cp.Problem(
        cp.Maximize(MU * p0.sum() + SIGMA * u @ p0 + reg),
        [u >= center - radius, u <= center + radius],
    )
    inner.solve(solver=cp.CLARABEL)
    assert np.isclose(inner.value, prob.value * m.obj_scale, rtol=1e-6)
    # worst case strictly above the nominal (centre) cost when the radius is positive
    assert prob.value * m.obj_scale > MU * p0.sum() + SIGMA * center @ p0 + reg + 1.0

    nominal = m.build()
    uset = tbro.BoxSet(24)
    rp = tbro.robust_counterpart(nominal.problem, uncertain=nominal.price, uset=uset)
    uset.center.value, uset.radius.value = center, radius
    rp.problem.solve(solver=cp.CLARABEL)
    assert np.isclose(rp.problem.value, prob.value, rtol=1e-6)


def test_task_loss_gradient_matches_finite_differences():
    m = DispatchModel(default_feeder(), price_mean=MU, price_scale=SIGMA, reg=100.0)
    nominal = m.build()
    uset = tbro.BoxSet(24)
    rp = tbro.robust_counterpart(nominal.problem, uncertain=nominal.price, uset=uset)
    layer = tbro.RobustLayer(rp.problem, rp.parameters, [nominal.x_ch, nominal.x_dis])
    rng = np.random.default_rng(2)
    y = torch.tensor(MU + SIGMA * (_price_pattern() + 0.3 * rng.normal(size=24)))
    c0 = torch.tensor(_price_pattern() + 0.1 * rng.normal(size=24))
    r0 = torch.tensor(0.4 + 0.2 * rng.random(24))

    def loss(c, r):
        res = layer(c, r)
        assert bool(res.ok)
        p_ch, p_dis = m.powers(*res.solution)
        return m.realised_cost(y[None], p_ch[None], p_dis[None])[0]

    c = c0.clone().requires_grad_()
    r = r0.clone().requires_grad_()
    loss(c, r).backward()
    assert c.grad.abs().max() > 1.0  # informative, not a zero LP gradient
    h = 1e-4
    for k in range(3):
        d_c = torch.tensor(rng.normal(size=24))
        d_r = torch.tensor(rng.normal(size=24))
        with torch.no_grad():
            fd = (loss(c0 + h * d_c, r0 + h * d_r) - loss(c0 - h * d_c, r0 - h * d_r)) / (2 * h)
        an = (c.grad * d_c).sum() + (r.grad * d_r).sum()
        assert torch.isclose(an, fd, rtol=2e-2, atol=0.5), (k, float(an), float(fd))


def test_dispatch_model_rejects_bad_input():
    f = default_feeder()
    with pytest.raises(ValueError, match="horizon"):
        DispatchModel(f, horizon=0)
    with pytest.raises(ValueError, match="price_scale"):
        DispatchModel(f, price_scale=-1.0)
    with pytest.raises(ValueError, match="price_mean"):
        DispatchModel(f, price_mean=float("nan"))
    with pytest.raises(ValueError, match="reg"):
        DispatchModel(f, reg=-1.0)
    with pytest.raises(ValueError, match="batteries"):
        DispatchModel(dataclasses.replace(f, batteries=()))


def test_loads_as_parameter_matches_constant_loads():
    f = dataclasses.replace(default_feeder(), v_min=0.962)
    m = DispatchModel(f, price_mean=MU, price_scale=SIGMA)
    const = m.build()
    param = m.build(loads_as_parameter=True)
    assert param.problem.is_dpp() and param.loads is not None
    u = _price_pattern()
    for dp in (const, param):
        dp.price.value = u
        dp.problem.solve(solver=cp.CLARABEL)
    assert np.isclose(const.problem.value, param.problem.value, rtol=1e-6)
    # heavier loads cost more and are a real parameter of the problem
    param.loads.value = 1.1 * m.p_load
    param.problem.solve(solver=cp.CLARABEL)
    assert param.problem.value > const.problem.value
