"""``RobustLayer.dual_values``: the multipliers the QP-form backends return are the
sensitivities of the optimal value to each constraint's right-hand side, on an LP and a QP."""

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import RobustLayer
from tbro.errors import UnsupportedProblemError


@pytest.mark.parametrize("backend", ["qp", "dense"])
@pytest.mark.parametrize("quad", [0.0, 0.5], ids=["lp", "qp"])
def test_dual_values_are_the_sensitivities_of_the_value(backend, quad):
    """dual of a constraint = ∂value/∂(its right-hand side), checked against autograd through the
    layer and against central finite differences, for equalities and inequalities."""
    rng = np.random.default_rng(3)
    x, rhs, cap = cp.Variable(4), cp.Parameter(2), cp.Parameter(4)
    eq = np.array([[1.0, 1.0, 0.0, 1.0], [0.0, 1.0, 1.0, -1.0]]) @ x == rhs
    ineq = x <= cap
    prob = cp.Problem(cp.Minimize(np.array([1.0, 2.0, -1.0, 0.5]) @ x
                                  + quad * cp.sum_squares(x)), [eq, ineq, x >= -3])
    layer = RobustLayer(prob, [rhs, cap], [x], backend=backend)
    r = torch.tensor(rng.uniform(0.5, 1.0, 2), requires_grad=True)
    c = torch.tensor(rng.uniform(0.2, 0.6, 4), requires_grad=True)
    out = layer(r, c)
    y_eq, y_in = layer.dual_values(eq), layer.dual_values(ineq)
    out.value.backward()
    assert torch.allclose(y_eq, r.grad, atol=1e-7)
    assert torch.allclose(y_in, c.grad, atol=1e-7)
    assert bool((y_in != 0).any())  # some cap is active, so the check has teeth
    h = 1e-6
    for arg, y in ((0, y_eq), (1, y_in)):
        base = [r.detach(), c.detach()]
        for i in range(len(base[arg])):
            plus, minus = list(base), list(base)
            e = torch.zeros_like(base[arg])
            e[i] = h
            plus[arg], minus[arg] = base[arg] + e, base[arg] - e
            fd = (layer(*plus).value - layer(*minus).value) / (2 * h)
            assert abs(float(fd) - float(y[i])) < 1e-5


def test_dual_values_need_a_qp_form_backend():
    x = cp.Variable(2)
    p = cp.Parameter(2)
    con = x == p
    layer = RobustLayer(cp.Problem(cp.Minimize(cp.sum(x)), [con]), [p], [x], backend="conic")
    layer(torch.ones(2, dtype=torch.float64))
    with pytest.raises(UnsupportedProblemError, match="returns no duals"):
        layer.dual_values(con)
