"""Every set: support function (dual side) equals the inner maximisation (primal side)."""

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import PICNN, BoxSet, EllipsoidSet, PICNNSet


def _support_value(S, z, values):
    for p, v in zip(S.parameters, values, strict=True):
        p.value = v
    zv = cp.Variable(S.n)
    h, cons = S.support(zv)
    prob = cp.Problem(cp.Minimize(h), [*cons, zv == z])
    prob.solve(solver=cp.CLARABEL)
    return prob.value


def _random_instances(kind, rng):
    n = 5
    if kind == "box":
        return BoxSet(n), [rng.normal(size=n), rng.uniform(0.1, 2, size=n)]
    if kind == "ellipsoid":
        return EllipsoidSet(n), [rng.normal(size=n), rng.normal(size=(n, n))]
    torch.manual_seed(int(rng.integers(1000)))
    g = PICNN(2, n, hidden=6, n_layers=2, y_in_output=False, eps=0.3).double()
    x = torch.randn(1, 2, dtype=torch.float64)
    q = float(g(x, torch.zeros(1, n, dtype=torch.float64)).detach()) + 1.0
    lift = g.lift(x, q)
    if kind == "picnn":
        S = PICNNSet(n, lift.n_rows, lift.n_aux, compact=True)
    elif kind == "picnn_bounds":
        S = PICNNSet(n, lift.n_rows, lift.n_aux, lower=-0.5, upper=0.7)
    else:  # intersected with the simplex: needs a set that meets it
        S = PICNNSet(n, lift.n_rows, lift.n_aux, simplex=True)
        q = float(g(x, torch.full((1, n), 1.0 / n, dtype=torch.float64)).detach()) + 0.2
        lift = g.lift(x, q)
    return S, [lift.A[0].detach().numpy(), lift.b[0].detach().numpy()]


@pytest.mark.parametrize("kind", ["box", "ellipsoid", "picnn", "picnn_bounds", "picnn_simplex"])
def test_primal_equals_dual(kind):
    rng = np.random.default_rng(hash(kind) % 2**32)
    for _ in range(4):
        S, values = _random_instances(kind, rng)
        z = rng.normal(size=S.n)
        primal, u = S.primal_max(z, *values)
        dual = _support_value(S, z, values)
        assert dual == pytest.approx(primal, abs=1e-5, rel=1e-5)
        assert S.contains(u, *values, tol=1e-5)


def test_box_support_closed_form_and_contains():
    S = BoxSet(3)
    c, r = np.array([1.0, -2.0, 0.5]), np.array([0.5, 1.0, 0.0])
    z = np.array([1.0, -1.0, 2.0])
    assert _support_value(S, z, [c, r]) == pytest.approx(c @ z + r @ np.abs(z), abs=1e-7)
    assert S.contains(c + 0.99 * r, c, r)
    assert not S.contains(c + 1.1 * r + np.array([0, 0, 0.1]), c, r)


def test_ellipsoid_uses_the_transpose():
    """h(z) = μᵀz + ‖Lᵀz‖ — with a non-symmetric L this differs from ‖Lz‖."""
    S = EllipsoidSet(2)
    mu, L = np.zeros(2), np.array([[1.0, 0.0], [3.0, 1.0]])
    z = np.array([1.0, 0.0])
    assert _support_value(S, z, [mu, L]) == pytest.approx(np.linalg.norm(L.T @ z), abs=1e-6)
    assert abs(np.linalg.norm(L.T @ z) - np.linalg.norm(L @ z)) > 0.5


def test_bad_values_rejected():
    S = BoxSet(3)
    with pytest.raises(ValueError, match="box_center"):
        S.contains(np.zeros(3), np.zeros(2), np.ones(3))
    with pytest.raises(ValueError, match="NaN"):
        S.contains(np.zeros(3), np.full(3, np.nan), np.ones(3))
    with pytest.raises(ValueError, match="n must"):
        BoxSet(0)
    with pytest.raises(ValueError, match="lower"):
        PICNNSet(2, 3, 0, lower=1.0, upper=0.0)
