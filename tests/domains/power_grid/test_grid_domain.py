"""PowerGridDomain on IEEE-13 with PJM data: config checks, data splits, and the facts the case
study rests on — limits / SOC / E_T = E_0 on every solution, voltage rows that bind (a non-zero
dual), robust feasibility for every point of the set, no collapse to a shifted-price nominal
dispatch, regret ≥ 0, the task loss = the hand-computed cost."""

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import torch

import tbro
from tbro_domains.power_grid.domain import PowerGridConfig, PowerGridDomain

ROOT = Path(__file__).resolve().parents[3]
PJM = ROOT.parent / "shared" / "data" / "pjm" / "storage_data.csv"
pytestmark = pytest.mark.skipif(not PJM.exists(), reason=f"PJM data not found at {PJM}")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def domain():
    d = PowerGridDomain.from_preset("quick", {"data_path": str(PJM), "opendss": False})
    d.data(1)
    return d


@pytest.fixture(scope="module")
def splits(domain):
    return domain.data(1)  # seed 1: a window whose test days (Dec 2014 - Feb 2015) include peaks


def _box_params(domain, sp, idx, widen=1.0):
    """A box around the truth in predictor units: price ± 0.5 sd, load/PV ± 0.3 sd."""
    y = sp.test[1][idx].double()
    r = torch.full_like(y, 0.3 * widen)
    r[:, :24] = 0.5 * widen
    return y[:, :24], r[:, :24], y[:, 24:48], r[:, 24:48], y[:, 48:], r[:, 48:]


def test_config_rejects_unknown_and_bad_keys():
    with pytest.raises(KeyError, match="not_a_key"):
        PowerGridDomain.from_preset("quick", {"not_a_key": 1})
    with pytest.raises(ValueError, match="sets"):
        PowerGridConfig(sets=("ellipsoid",))
    with pytest.raises(ValueError, match="window_days"):
        PowerGridConfig(window_days=10)
    with pytest.raises(ValueError, match="penalty"):
        PowerGridConfig(penalty=(-1.0, 0.0))
    with pytest.raises(ValueError, match="margins"):
        PowerGridConfig(margins="some")


def test_splits_are_chronological_per_seed_and_standardised_on_training_days(domain, splits):
    days = splits.info["days"]
    assert days["train"].max() < days["cal"].min() < days["val"].min() < days["test"].min()
    other = domain.data(2).info["days"]
    assert other["train"][0] != days["train"][0]  # data seeds move the window
    u = splits.train[1]
    for sl in (slice(0, 24), slice(24, 48)):
        assert abs(float(u[:, sl].mean())) < 1e-4 and abs(float(u[:, sl].std()) - 1) < 2e-2
    y = domain.physical(splits.test[1].double(), splits)
    assert np.allclose(y.numpy(), domain.daily.Y[days["test"]], atol=1e-3)


def _decide_box(domain, sp, idx, widen=1.0):
    kind = domain.make_predictor("box", sp)
    task = domain.task(sp)
    return task, task.decide(kind.make_set(), _box_params(domain, sp, idx, widen))


def test_every_solution_keeps_limits_soc_and_the_terminal_energy(domain, splits):
    idx = torch.arange(0, len(splits.test[0]), 6)
    task, res = _decide_box(domain, splits, idx)
    assert bool(res.ok.all())
    m = domain.model
    p_ch, p_dis = m.powers(*res.solution)
    for i in range(len(idx)):
        viol = m.check(p_ch[i].detach().numpy(), p_dis[i].detach().numpy())
        assert max(viol.values()) < 1e-6, viol
    point = task.decide_point(splits.test[1][idx])
    pc, pd = m.powers(*point.solution)
    for i in range(len(idx)):
        assert max(m.check(pc[i].numpy(), pd[i].numpy()).values()) < 1e-6


def test_task_loss_is_the_hand_computed_cost(domain, splits):
    idx = torch.arange(3)
    task, res = _decide_box(domain, splits, idx)
    m = domain.model
    p_ch, p_dis = (t.detach().numpy() for t in m.powers(*res.solution))
    y = domain.physical(splits.test[1][idx].double(), splits).numpy()
    manual = []
    for i in range(3):
        price, load, pv = y[i, :24], y[i, 24:48], y[i, 48:]
        n_ph = np.array([len(b.phases) for b in domain.network.batteries])
        energy = float(price @ (n_ph @ (p_ch[i] - p_dis[i])))  # S_b = 1 MVA, dt = 1 h
        net = p_dis[i] - p_ch[i]
        w = (m.w_base[None] + load[:, None] * m.a_load[None] + pv[:, None] * m.b_pv[None]
             + (m.G @ net).T)
        v = np.sqrt(w)
        v_lo = v - m.margin_lo[None]
        v_hi = v + m.margin_hi[None]
        under = np.maximum(m.v_min - v_lo, 0).sum()
        over = np.maximum(v_hi - m.v_max, 0).sum()
        reg = m.reg * ((p_ch[i] ** 2).sum() + (p_dis[i] ** 2).sum())
        manual.append(energy + m.penalty_under * under + m.penalty_over * over + reg)
    loss = domain.task_loss(splits.test[1][idx], res, None, splits).detach().numpy()
    assert np.allclose(loss * domain.config.task_scale, manual, rtol=1e-8, atol=1e-6)


def test_voltage_rows_bind_on_some_days(domain, splits):
    """Perfect foresight on every test day: some voltage row has a non-zero dual on some day."""
    m = domain.model
    dp = m.build()
    y = domain.physical(splits.test[1].double(), splits).numpy()
    volt = [c for c in dp.problem.constraints if c.args and dp.slack is not None
            and dp.slack.id in {v.id for v in c.variables()}]
    assert volt
    binding_days = 0
    for i in range(len(y)):
        dp.data.value = y[i]
        dp.problem.solve(solver=cp.CLARABEL)
        assert dp.problem.status == "optimal"
        duals = np.concatenate([np.atleast_1d(c.dual_value) for c in volt])
        binding_days += bool(np.abs(duals).max() > 1e-6)
    assert binding_days >= 1, "no voltage row binds on any test day"


def test_robust_dispatch_keeps_every_point_of_the_set_within_its_soft_limits(domain, splits):
    """The robust problem solved directly (Clarabel): for kept voltage rows and hours, the worst
    case over the product set — found by an LP over the set, not the closed form the builder
    used — of ``w − slack`` stays within the limit (the slack the objective pays for covers every
    point of the set)."""
    m = domain.model
    idx = torch.tensor([0, 10])
    params = _box_params(domain, splits, idx, widen=2.0)
    uset = domain.make_predictor("box", splits).make_set()
    task = domain.task(splits)
    pset = task.problem_set(uset)
    phys = task.problem_params(uset, params)
    T, keep = m.T, m.keep
    dp = m.build()
    rp = tbro.robust_counterpart(dp.problem, dp.data, pset.image())
    for i in range(len(idx)):
        vals = [p[i].numpy() for p in phys]
        for prm, v in zip(rp.uset.parameters, vals, strict=True):
            prm.value = v
        rp.problem.solve(solver=cp.CLARABEL)
        assert rp.problem.status == "optimal"
        p_ch = m.p_max[:, None] * dp.x_ch.value
        p_dis = m.p_max[:, None] * dp.x_dis.value
        slack = dp.slack.value.reshape(T, len(keep))
        net = p_dis - p_ch
        for t in range(0, T, 3):
            for j, (r, sgn) in enumerate(keep):
                z = np.zeros(3 * T)
                z[T + t] = m.a_load[r]
                z[2 * T + t] = m.b_pv[r]
                const = m.w_base[r] + m.G[r] @ net[:, t]
                if sgn > 0:
                    worst = const + pset.primal_max(z, *vals)[0] - slack[t, j]
                    assert worst <= m.w_hi[r] + 1e-6
                else:
                    worst = const - pset.primal_max(-z, *vals)[0] + slack[t, j]
                    assert worst >= m.w_lo[r] - 1e-6


def test_robust_dispatch_is_not_a_nominal_dispatch_at_a_shifted_price(domain, splits):
    """The old case study's collapse: the box-robust dispatch equalled the nominal one at the
    upper price. Here the net load enters the constraints, so on some day the robust dispatch
    differs from the nominal dispatch at every shifted price c + k·r (k in [-1, 1])."""
    m = domain.model
    idx = torch.arange(0, len(splits.test[0]), 5)
    task, res = _decide_box(domain, splits, idx, widen=2.0)
    p_rob = torch.cat([t.detach() for t in m.powers(*res.solution)], 1).numpy()
    c, r, cl, _, cp_, _ = (t.numpy() for t in _box_params(domain, splits, idx, widen=2.0))
    cn = np.concatenate([cl, cp_], 1)
    differs = 0
    for i in range(len(idx)):
        gaps = []
        for k in np.linspace(-1, 1, 9):
            u = np.concatenate([c[i] + k * r[i], cn[i]])
            y = domain.physical(torch.tensor(u), splits).numpy()
            pc, pd, _ = m.solve_point(y)
            gaps.append(np.abs(np.concatenate([pc, pd], 0) - p_rob[i]).max())
        differs += min(gaps) > 1e-3
    assert differs >= 1


def test_regret_against_perfect_foresight_is_nonnegative(domain, splits):
    """The LP objective at the true data of any feasible dispatch is ≥ perfect foresight's."""
    m = domain.model
    idx = torch.arange(0, len(splits.test[0]), 7)
    task, res = _decide_box(domain, splits, idx)
    y = domain.physical(splits.test[1][idx].double(), splits).numpy()
    p_ch, p_dis = (t.detach().numpy() for t in m.powers(*res.solution))
    dp = m.build()
    for i in range(len(idx)):
        _, _, best = m.solve_point(y[i])
        dp.data.value = y[i]
        fixed = cp.Problem(dp.problem.objective, dp.problem.constraints + [
            dp.x_ch == p_ch[i] / m.p_max[:, None], dp.x_dis == p_dis[i] / m.p_max[:, None]])
        fixed.solve(solver=cp.CLARABEL)
        assert fixed.status == "optimal"
        assert fixed.value * m.obj_scale >= best - 1e-6


def test_product_predictor_and_bounds(domain, splits):
    for kind in ("box", "picnn"):
        p = domain.make_predictor(kind, splits)
        assert isinstance(p, tbro.ProductPredictor) and p.n == 72
        assert [q.n for q in p.parts] == [24, 24, 24]
    with pytest.raises(ValueError, match="set_kind"):
        domain.make_predictor("ellipsoid", splits)
    nominal = domain.nominal(splits)
    lo, hi = nominal.bounds
    assert lo[:24].max() <= 0 and hi[:24].min() > 100
