"""The residual-checked ``ok`` mask: inaccurate, starved and infeasible solves are caught by every
backend, with a reason; accurate solves pass."""

import re

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp
import torch

from tbro import RobustLayer
from tbro.layers.canonical import ConeDims
from tbro.layers.residuals import residuals


def _badly_scaled():
    """Feasible but badly scaled QP: sum x = 1e4 with a quadratic weight 1e-7."""
    n = 20
    x, c = cp.Variable(n), cp.Parameter(n)
    prob = cp.Problem(cp.Minimize(c @ x + 1e-7 * cp.sum_squares(x)),
                      [cp.sum(x) == 1e4, x >= 0, x <= 2e3])
    cv = np.linspace(0.1, 1.0, n)
    c.value = cv
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    return prob, c, x, torch.tensor(cv)[None], prob.value


def test_badly_scaled_qp_is_either_accurate_or_masked():
    prob, c, x, cv, ref = _badly_scaled()
    for backend, args in (("qp", {}), ("conic", {"solve_method": "SCS", "eps_abs": 1e-4,
                                                  "eps_rel": 1e-4}),
                          ("cvxpylayers", {"eps_abs": 1e-4, "eps_rel": 1e-4})):
        layer = RobustLayer(prob, [c], [x], backend=backend, solver_args=args)
        out = layer(cv)
        if bool(out.ok[0]):
            assert float(out.value[0]) == pytest.approx(ref, rel=1e-6), backend
        else:
            assert torch.isnan(out.value[0]) and layer.last_failures, backend
    # the default backend solves it accurately; loose SCS (SCS's answer is 2290.9 vs 1949.4) is masked
    assert bool(RobustLayer(prob, [c], [x])(cv).ok[0])
    loose = RobustLayer(prob, [c], [x], backend="cvxpylayers",
                        solver_args={"eps_abs": 1e-4, "eps_rel": 1e-4})
    # masked either way: SCS's loose point violates a constraint (seen with SCS 3.3.2) or, when
    # feasible, its objective is far from the certified optimum (seen with earlier versions)
    assert not bool(loose(cv).ok[0])
    assert re.search("certified optimum|primal residual", loose.last_failures[0])


@pytest.mark.parametrize("backend,args", [("qp", {"max_iter": 3}),
                                          ("qp", {"solver": "clarabel", "max_iter": 3}),
                                          ("conic", {"solve_method": "SCS", "max_iters": 3}),
                                          ("conic", {"max_iter": 3}),
                                          ("cvxpylayers", {"max_iters": 3})])
def test_starved_solver_is_masked(backend, args):
    prob, c, x, cv, _ = _badly_scaled()
    layer = RobustLayer(prob, [c], [x], backend=backend, solver_args=args)
    out = layer(cv)
    assert not bool(out.ok[0]) and torch.isnan(out.value[0]) and torch.isnan(out.solution[0]).all()
    assert "member 0" in layer.last_failures[0]


@pytest.mark.parametrize("backend,args", [("qp", {}), ("qp", {"solver": "clarabel"}),
                                          ("conic", {}),
                                          ("cvxpylayers", {"solve_method": "Clarabel"}),
                                          ("cvxpylayers", {})])
def test_infeasible_member_is_masked_and_the_others_are_right(backend, args):
    y, b = cp.Variable(2), cp.Parameter(2)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(y) + cp.sum(y)), [y >= b, cp.sum(y) <= 1])
    layer = RobustLayer(prob, [b], [y], backend=backend, solver_args=args)
    bb = torch.tensor([[0.2, 0.1], [2.0, 2.0]], dtype=torch.float64, requires_grad=True)
    out = layer(bb)
    assert out.ok.tolist() == [True, False]
    assert torch.allclose(out.solution[0][0], torch.tensor([0.2, 0.1], dtype=torch.float64),
                          atol=1e-5)
    assert any("member 1" in r for r in layer.last_failures)
    out.value[out.ok].sum().backward()
    # d/db (|b|^2 + sum b) at the active bound b = (0.2, 0.1)
    assert torch.allclose(bb.grad[0], torch.tensor([1.4, 1.2], dtype=torch.float64), atol=1e-4)
    assert torch.equal(bb.grad[1], torch.zeros(2, dtype=torch.float64))


def test_residuals_are_the_stated_formulas():
    # min x1 + x2 s.t. x1 + x2 = 1 (zero cone), x >= 0 written as -x + s = 0, s >= 0
    dims = ConeDims(zero=1, nonneg=2, soc=())
    a = sp.csc_matrix(np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]))
    b = np.array([1.0, 0.0, 0.0])
    q = np.array([1.0, 1.0])
    p = sp.csc_matrix((2, 2))
    exact = residuals(p, q, a, b, dims, np.array([0.5, 0.5]), np.array([-1.0, 0.0, 0.0]))
    assert exact.primal == 0 and exact.dual == 0 and exact.gap == 0 and exact.dual_cone == 0
    assert exact.failure(1e-9) is None
    # x violates x2 >= 0 by 0.1 and the equality by 0.1: primal residual 0.1 / (1 + 1)
    bad = residuals(p, q, a, b, dims, np.array([1.0, -0.1]), np.array([-1.0, 0.0, 0.0]))
    assert bad.primal == pytest.approx(0.1 / 2.0)
    assert "primal residual" in bad.failure(1e-3)
    # a dual with a negative inequality multiplier violates the dual cone
    dc = residuals(p, q, a, b, dims, np.array([0.5, 0.5]), np.array([-1.0, -0.5, 0.0]))
    assert dc.dual_cone == pytest.approx(0.5 / 2.0)
    # a feasible non-optimal pair has a duality gap: pobj = 1, dobj = -b'z = 0.5
    gap = residuals(p, q, a, b, dims, np.array([0.5, 0.5]), np.array([-0.5, 0.5, 0.5]))
    assert gap.gap == pytest.approx(0.5 / 2.0)
    assert residuals(p, q, a, b, dims, np.array([np.nan, 0.0]), np.zeros(3)).failure(1.0)
