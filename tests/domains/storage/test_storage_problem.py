"""Battery problem: perfect foresight against an independent cvxpy solve, box counterpart checks."""

from __future__ import annotations

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro_domains.storage.data import load_storage_data
from tbro_domains.storage.problem import (
    BatteryParams,
    battery_problem,
    box_robust_problem,
    perfect_foresight,
    realised_cost,
    realised_cost_np,
)

REPO = Path(__file__).resolve().parents[3]
DATA = REPO / ".." / "shared" / "data" / "pjm" / "storage_data.csv"


def _direct(y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Textbook formulation, written independently: SOC vector of length 25 with s_0 = 1/2."""
    T = len(y)
    zin, zout, s = cp.Variable(T), cp.Variable(T), cp.Variable(T + 1)
    cons = [s[0] == 0.5, zin >= 0, zin <= 0.5, zout >= 0, zout <= 0.2, s >= 0, s <= 1]
    cons += [s[t + 1] == s[t] + 0.9 * zin[t] - zout[t] for t in range(T)]
    obj = y @ zin - y @ zout + 0.1 * cp.sum_squares(s - 0.5)
    obj = obj + 0.05 * cp.sum_squares(zin) + 0.05 * cp.sum_squares(zout)
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=cp.CLARABEL)
    return float(prob.value), zin.value, zout.value


def _known_day() -> np.ndarray:
    if DATA.is_file():
        d = load_storage_data(DATA)
        return d.Y[np.flatnonzero(d.dates == np.datetime64("2016-07-21"))[0]]
    # Without the data file: a fixed synthetic day with a midday peak (still a real check).
    h = np.arange(24)
    return 30 + 25 * np.exp(-((h - 17) ** 2) / 8.0) - 8 * np.exp(-((h - 4) ** 2) / 6.0)


def test_perfect_foresight_matches_direct_solve() -> None:
    y = _known_day()
    pf = perfect_foresight(y)
    value, zin, zout = _direct(y)
    assert pf.cost[0] == pytest.approx(value, abs=1e-5)
    np.testing.assert_allclose(pf.z_in[0], zin, atol=1e-4)
    np.testing.assert_allclose(pf.z_out[0], zout, atol=1e-4)
    assert pf.cost[0] < 0  # a day with a price spread is profitable
    # SOC dynamics and bounds hold in the returned solution.
    soc = 0.5 + np.cumsum(0.9 * pf.z_in[0] - pf.z_out[0])
    np.testing.assert_allclose(pf.z_soc[0], soc, atol=1e-6)
    assert pf.z_soc.min() >= -1e-7 and pf.z_soc.max() <= 1 + 1e-7


def test_perfect_foresight_batches_days_independently() -> None:
    y = _known_day()
    ys = np.stack([y, y[::-1], np.full(24, 40.0)])
    pf = perfect_foresight(ys)
    for i in range(3):
        assert pf.cost[i] == pytest.approx(_direct(ys[i])[0], abs=1e-5)
    # Flat prices: charging only loses energy (efficiency 0.9), so the optimum never charges
    # and sells part of the initial charge (no terminal-SOC constraint in this model).
    np.testing.assert_allclose(pf.z_in[2], 0.0, atol=1e-6)
    assert pf.cost[2] < 0 and pf.z_out[2].sum() > 0
    with pytest.raises(ValueError, match="prices"):
        perfect_foresight(np.ones((2, 23)))


def test_realised_cost_torch_equals_numpy() -> None:
    rng = np.random.default_rng(1)
    y, zi, zo, zs = (rng.uniform(0, 1, (5, 24)) for _ in range(4))
    ref = realised_cost_np(y, zi, zo, zs)
    got = realised_cost(*(torch.tensor(a) for a in (y, zi, zo, zs)))
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-12)


def test_nominal_problem_is_dpp_and_agrees() -> None:
    bp = battery_problem()
    assert bp.problem.is_dpp()
    y = _known_day()
    bp.parameters[0].value = y
    bp.problem.solve(solver=cp.CLARABEL)
    assert bp.problem.value == pytest.approx(perfect_foresight(y).cost[0], abs=1e-5)


def test_box_counterpart_value_is_worst_case_cost() -> None:
    y = _known_day()
    rb = box_robust_problem()
    c, r = rb.parameters
    c.value, r.value = y, 0.2 * y
    rb.problem.solve(solver=cp.CLARABEL)
    zi, zo, zs = rb.z_in.value, rb.z_out.value, rb.z_soc.value
    # Inner max over the box solved directly as an LP at the robust decision.
    u = cp.Variable(24)
    inner = cp.Problem(cp.Maximize(u @ (zi - zo)), [u >= y - 0.2 * y, u <= y + 0.2 * y])
    inner.solve(solver=cp.CLARABEL)
    reg = realised_cost_np(np.zeros(24), zi, zo, zs)
    assert rb.problem.value == pytest.approx(inner.value + reg, abs=1e-5)
    # Robustness costs: the worst case is no better than the nominal optimum at the centre.
    assert rb.problem.value >= perfect_foresight(y).cost[0] - 1e-6
    # Zero radius recovers the nominal problem.
    r.value = np.zeros(24)
    rb.problem.solve(solver=cp.CLARABEL)
    assert rb.problem.value == pytest.approx(perfect_foresight(y).cost[0], abs=1e-5)


def test_battery_params_validation() -> None:
    with pytest.raises(ValueError, match="efficiency"):
        BatteryParams(efficiency=0.0)
    with pytest.raises(ValueError, match="soc_weight"):
        BatteryParams(soc_weight=-1.0)
