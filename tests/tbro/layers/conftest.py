"""Shared by the backend tests: the edge-shaped problems every backend must solve alike."""

from collections.abc import Callable

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import RobustLayer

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
