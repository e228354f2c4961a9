"""The storage problem through the core's RobustTask: the robust value equals the worst case found
by solving the inner max directly, for box, ellipsoid and PICNN sets (predicted in standardised
units, mapped to $/MWh by the core), and the price-bound guard is detected."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import torch

import tbro
from tbro_domains.storage.problem import box_robust_problem, realised_cost_np
from tbro_domains.storage.robust import battery_nominal, bound_hits

T = 24
H = np.arange(T)
PRICE = 30 + 25 * np.exp(-((H - 17) ** 2) / 8.0) - 8 * np.exp(-((H - 4) ** 2) / 6.0)
MU = torch.tensor(PRICE, dtype=torch.float64)
SD = torch.tensor(8.0 + H / 3.0, dtype=torch.float64)


def _inner_max(set_kind: str, d: np.ndarray, params: list[np.ndarray], lower: float,
               upper: float) -> float:
    """max_{y in set} yᵀd solved as a plain cvxpy problem (primal side, no support function)."""
    y = cp.Variable(T)
    if set_kind == "box":
        c, r = params
        cons = [y >= c - r, y <= c + r]
    elif set_kind == "ellipsoid":
        m, L = params
        w = cp.Variable(T)
        cons = [y == m + L @ w, cp.norm(w, 2) <= 1]
    else:
        A, b = params
        s = cp.Variable(A.shape[1] - T)
        cons = [A[:, :T] @ y + A[:, T:] @ s <= b, y >= lower, y <= upper]
    prob = cp.Problem(cp.Maximize(d @ y), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(prob.value)


def _task(lower: float = 0.0, upper: float = 1000.0, mapped: bool = True) -> tbro.RobustTask:
    return tbro.RobustTask(lambda: battery_nominal(None, lower, upper), lambda y, r, x: y,
                           target_map=tbro.AffineMap(MU, SD) if mapped else None)


def _uset(set_kind: str, params: tuple[torch.Tensor, ...]) -> tbro.UncertaintySet:
    if set_kind == "box":
        return tbro.BoxSet(T)
    if set_kind == "ellipsoid":
        return tbro.EllipsoidSet(T)
    A = params[0]
    return tbro.PICNNSet(T, A.shape[-2], A.shape[-1] - T, compact=True)


def _std_params(set_kind: str, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    """Batched (B=2) set parameters in standardised units."""
    if set_kind == "box":
        c = torch.tensor(rng.normal(0, 0.3, (2, T)))
        return c, torch.tensor(rng.uniform(0.2, 1.0, (2, T)))
    if set_kind == "ellipsoid":
        L = torch.tensor(np.tril(rng.normal(0, 0.2, (2, T, T))) + 0.5 * np.eye(T))
        return torch.tensor(rng.normal(0, 0.3, (2, T))), L
    torch.manual_seed(0)
    net = tbro.PICNN(3, T, hidden=8, n_layers=2, eps=0.05).double()
    x = torch.tensor(rng.normal(size=(2, 3)))
    y0 = torch.zeros(2, T, dtype=torch.float64)
    q = net(x, y0) + 1.0  # the centre is strictly inside: non-empty set
    lift = net.lift(x, q.detach())
    return lift.A.detach(), lift.b.detach()


@pytest.mark.parametrize("set_kind", ["box", "ellipsoid", "picnn"])
def test_robust_value_equals_direct_inner_max(set_kind: str) -> None:
    rng = np.random.default_rng(7)
    task = _task(0.0, 300.0)
    params = _std_params(set_kind, rng)
    uset = _uset(set_kind, params)
    res = task.decide(uset, params)
    pp = task.problem_params(uset, params)
    assert bool(res.ok.all())
    zi, zo, zs = (t.detach().numpy() for t in res.solution)
    for i in range(2):
        reg = realised_cost_np(np.zeros(T), zi[i], zo[i], zs[i])
        worst = _inner_max(set_kind, zi[i] - zo[i], [p[i].numpy() for p in pp], 0.0, 300.0)
        assert float(res.value[i]) == pytest.approx(reg + worst, rel=1e-4, abs=1e-4)
        # The robust decision trades; otherwise the check would be vacuous.
        assert np.abs(zi[i] - zo[i]).max() > 1e-3


def test_tbro_box_counterpart_matches_hand_written() -> None:
    task = _task(mapped=False)
    c = torch.tensor(PRICE)
    r = torch.tensor(0.3 * PRICE)
    res = task.decide(tbro.BoxSet(T), (c, r))
    hand = box_robust_problem()
    hand.parameters[0].value, hand.parameters[1].value = PRICE, 0.3 * PRICE
    hand.problem.solve(solver=cp.CLARABEL)
    assert float(res.value) == pytest.approx(hand.problem.value, rel=1e-5, abs=1e-5)


def test_picnn_sets_get_the_price_bounds_and_one_layer_per_structure() -> None:
    rng = np.random.default_rng(7)
    task = _task(45.0, 300.0)
    params = _std_params("picnn", rng)
    pset = task.problem_set(_uset("picnn", params))
    assert np.allclose(pset.lower, 45.0) and np.allclose(pset.upper, 300.0)
    assert task.layer(_uset("picnn", params)) is task.layer(_uset("picnn", params))
    assert task.problem_set(tbro.BoxSet(T)).signature() == ("BoxSet", T)  # boxes stay unbounded
    with pytest.raises(ValueError, match="price_lower"):
        battery_nominal(None, 5.0, 1.0)


def test_bound_hits() -> None:
    rng = np.random.default_rng(7)
    A, b = _std_params("picnn", rng)
    # A huge q makes the sublevel set reach far below $45: with price_lower = 45 the worst case
    # of every discharge hour sits on the bound, the battery still sells, and the guard is hit.
    big = (A, b + 1e4 * (torch.arange(b.shape[-1]) == b.shape[-1] - 1))
    guarded = _task(45.0, 300.0)
    uset = _uset("picnn", big)
    res = guarded.decide(uset, big)
    pp = guarded.problem_params(uset, big)
    assert float(res.solution[1].sum()) > 0.1
    assert bound_hits(guarded.problem_set(uset), pp, res.solution[0], res.solution[1]).all()
    # The moderate set of the other tests lies inside [0, 300]: no hit.
    task = _task(0.0, 300.0)
    res = task.decide(uset, (A, b))
    pp = task.problem_params(uset, (A, b))
    assert not bound_hits(task.problem_set(uset), pp, res.solution[0], res.solution[1]).any()
    box = task.problem_set(tbro.BoxSet(T))
    assert not bound_hits(box, pp, res.solution[0], res.solution[1]).any()
