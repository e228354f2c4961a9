"""Shared by the backend tests: a box-robust QP with its batched inputs, and the edge-shaped
problems every backend must solve alike."""

from collections.abc import Callable

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import BoxSet, RobustLayer, RobustProblem, robust_counterpart

EDGE_SHAPES = ("unconstrained", "equality_only", "matrix_variable_maximize")


def edge_shape_problem(case: str) -> tuple[cp.Problem, list, list, list[np.ndarray]]:
    """No constraints / only equalities / a 2-D variable (Fortran order), a scalar parameter and
    a Maximize objective: ``(problem, parameters, variables, parameter values)``."""
    x, a = cp.Variable(3), cp.Parameter(3)
    if case == "unconstrained":
        return (cp.Problem(cp.Minimize(cp.sum_squares(x - a))), [a], [x],
                [np.array([1.0, 2.0, 3.0])])
    if case == "equality_only":
        return (cp.Problem(cp.Minimize(cp.sum_squares(x - a)), [cp.sum(x) == 1]), [a], [x],
                [np.array([1.0, 2.0, 3.0])])
    if case == "matrix_variable_maximize":
        X, A, s = cp.Variable((2, 3)), cp.Parameter((2, 3)), cp.Parameter()
        prob = cp.Problem(cp.Maximize(cp.sum(cp.multiply(A, X)) - s * cp.sum(X)
                                      - cp.sum_squares(X)), [X <= 1])
        return prob, [A, s], [X], [np.arange(6.0).reshape(2, 3), np.array(0.3)]
    raise ValueError(f"unknown edge shape {case!r}")


@pytest.fixture
def assert_edge_shape_agrees() -> Callable[[str, str, str], None]:
    """``(case, backend, reference)``: value, solution and the gradient of value + Σ solution
    with respect to every parameter equal between the two backends (atol 1e-7)."""

    def check(case: str, backend: str, reference: str) -> None:
        prob, params, var, vals = edge_shape_problem(case)
        outs = []
        for name in (backend, reference):
            layer = RobustLayer(prob, params, var, backend=name)
            ts = [torch.tensor(v)[None].requires_grad_(True) for v in vals]
            o = layer(*ts)
            assert o.ok.all(), layer.last_failures
            g = torch.autograd.grad(o.value.sum() + sum(s_.sum() for s_ in o.solution), ts)
            outs.append((o, g))
        (o, g), (r, gr) = outs
        assert torch.allclose(o.value, r.value, atol=1e-7)
        assert torch.allclose(o.solution[0], r.solution[0], atol=1e-7)
        for a_, b_ in zip(g, gr, strict=True):
            assert torch.allclose(a_, b_, atol=1e-7)

    return check


@pytest.fixture
def box_robust_qp() -> tuple[RobustProblem, cp.Variable, np.ndarray]:
    """``(robust problem, x, Q)``: min u·x + ½ xᵀQx − a·x over G x ≤ h, Σx = 1, −0.3 ≤ x ≤ 0.8,
    robust in u over a box; Q has off-diagonal entries. Parameters: u, a, G, h (n = 6, m = 4)."""
    n, m = 6, 4
    rng = np.random.default_rng(0)
    x = cp.Variable(n)
    u, a = cp.Parameter(n, name="u"), cp.Parameter(n, name="a")
    g_mat, h = cp.Parameter((m, n), name="G"), cp.Parameter(m, name="h")
    half = rng.normal(size=(n, n))
    q_mat = half @ half.T / n + 0.1 * np.eye(n)
    prob = cp.Problem(cp.Minimize(u @ x + 0.5 * cp.quad_form(x, q_mat) - a @ x),
                      [g_mat @ x <= h, cp.sum(x) == 1, x >= -0.3, x <= 0.8])
    return robust_counterpart(prob, u, BoxSet(n)), x, q_mat


@pytest.fixture
def box_robust_qp_inputs() -> tuple[torch.Tensor, ...]:
    """A batch of 3 float64 inputs of :func:`box_robust_qp` in the robust problem's parameter
    order: box centre, box radius (> 0.1), a, G, h (> 0.2)."""
    n, m, batch = 6, 4, 3
    g = torch.Generator().manual_seed(1)
    return (torch.randn(batch, n, generator=g, dtype=torch.float64),
            0.1 + torch.rand(batch, n, generator=g, dtype=torch.float64),
            torch.randn(batch, n, generator=g, dtype=torch.float64),
            torch.randn(batch, m, n, generator=g, dtype=torch.float64),
            0.2 + torch.rand(batch, m, generator=g, dtype=torch.float64))
