"""RobustLayer: values, finite-difference gradients, batching, failure masks, input errors."""

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import BoxSet, RobustLayer, robust_counterpart


def _box_layer(n=4):
    x = cp.Variable(n)
    u = cp.Parameter(n, name="u")
    a = cp.Parameter(n, name="a")
    nominal = cp.Problem(cp.Minimize(u @ x + 0.5 * cp.sum_squares(x - a)), [cp.sum(x) == 1])
    rp = robust_counterpart(nominal, u, BoxSet(n))
    return RobustLayer.from_robust(rp, variables=[x]), rp


def _inputs(seed=0, n=4, batch=None):
    g = torch.Generator().manual_seed(seed)
    shape = (n,) if batch is None else (batch, n)
    c = torch.randn(*shape, generator=g, dtype=torch.float64)
    r = 0.2 + torch.rand(*shape, generator=g, dtype=torch.float64)
    a = torch.randn(*shape, generator=g, dtype=torch.float64)
    return c, r, a


def test_value_matches_cvxpy_solve():
    layer, rp = _box_layer()
    c, r, a = _inputs()
    res = layer(c, r, a)
    for p, v in zip(rp.parameters, (c, r, a), strict=True):
        p.value = v.numpy()
    rp.problem.solve(solver=cp.CLARABEL)
    assert float(res.value) == pytest.approx(rp.problem.value, abs=1e-6)
    assert bool(res.ok)


def test_gradients_match_central_finite_differences():
    layer, _ = _box_layer()
    c, r, a = (t.clone().requires_grad_(True) for t in _inputs(seed=3))
    w = torch.tensor([0.3, -1.0, 0.7, 0.2], dtype=torch.float64)

    def f(c_, r_, a_):
        res = layer(c_, r_, a_)
        return res.value + w @ res.solution[0]

    out = f(c, r, a)
    out.backward()
    h = 1e-5
    for t, name in ((c, "center"), (r, "radius"), (a, "a")):
        for i in range(4):
            e = torch.zeros(4, dtype=torch.float64)
            e[i] = h
            args = [c.detach(), r.detach(), a.detach()]
            k = {"center": 0, "radius": 1, "a": 2}[name]
            plus, minus = list(args), list(args)
            plus[k], minus[k] = args[k] + e, args[k] - e
            with torch.no_grad():
                fd = (f(*plus) - f(*minus)) / (2 * h)
            assert float(t.grad[i]) == pytest.approx(float(fd), abs=2e-4), (name, i)


def test_batching_and_broadcasting():
    layer, _ = _box_layer()
    c, r, a = _inputs(seed=1, batch=3)
    res = layer(c, r, a[0])           # a unbatched: broadcast
    assert res.solution[0].shape == (3, 4) and res.value.shape == (3,) and res.ok.shape == (3,)
    single = layer(c[1], r[1], a[0])
    assert torch.allclose(res.solution[0][1], single.solution[0], atol=1e-6)
    one = layer(c[:1], r[:1], a[:1])  # batch of one keeps its batch dimension
    assert one.solution[0].shape == (1, 4)


def test_infeasible_member_is_nan_and_masked():
    x = cp.Variable(2)
    b = cp.Parameter(2, name="b")
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum(x)), [x >= b, cp.sum(x) <= 1])
    layer = RobustLayer(prob, [b], [x])
    bb = torch.tensor([[0.0, 0.0], [0.2, 0.1], [2.0, 2.0]], dtype=torch.float64, requires_grad=True)
    res = layer(bb)
    assert res.ok.tolist() == [True, True, False]
    assert torch.isnan(res.solution[0][2]).all() and torch.isnan(res.value[2])
    assert torch.allclose(res.solution[0][1], torch.tensor([0.2, 0.1], dtype=torch.float64),
                          atol=1e-5)
    res.value[res.ok].sum().backward()
    assert torch.allclose(bb.grad[1], torch.tensor([1.4, 1.2], dtype=torch.float64), atol=1e-4)
    assert torch.equal(bb.grad[2], torch.zeros(2, dtype=torch.float64))
    assert layer.last_failures and "member 2" in layer.last_failures[0]


def test_solver_args_per_call_are_used():
    layer, _ = _box_layer()
    c, r, a = _inputs(seed=2)
    assert layer.backend_name == "qp"
    starved = layer(c, r, a, solver_args={"max_iter": 1})  # PIQP cannot finish in 1 step
    assert not bool(starved.ok) and "member 0" in layer.last_failures[0]
    starved = layer(c, r, a, solver_args={"solver": "clarabel", "max_iter": 1})
    assert not bool(starved.ok) and "clarabel" in layer.last_failures[0]
    assert bool(layer(c, r, a).ok)
    both = layer(c, r, a, solver_args={"solver": "clarabel"})
    assert torch.allclose(both.solution[0], layer(c, r, a).solution[0], atol=1e-7)
    with pytest.raises(ValueError, match="unknown PIQP setting 'eps_bogus'"):
        layer(c, r, a, solver_args={"eps_bogus": 1e-3})
    with pytest.raises(ValueError, match="unknown Clarabel setting 'eps_abs'"):
        layer(c, r, a, solver_args={"solver": "clarabel", "eps_abs": 1e-3})
    with pytest.raises(ValueError, match="solver must be one of"):
        layer(c, r, a, solver_args={"solver": "osqp"})


def test_bad_inputs_name_the_parameter():
    layer, _ = _box_layer()
    c, r, a = _inputs()
    with pytest.raises(ValueError, match="box_radius must be non-negative"):
        layer(c, -r, a)
    with pytest.raises(ValueError, match="box_center contains NaN"):
        layer(torch.full_like(c, float("nan")), r, a)
    with pytest.raises(ValueError, match="a must have shape"):
        layer(c, r, a[:3])
    with pytest.raises(ValueError, match="expects 3 tensors"):
        layer(c, r)
    with pytest.raises(ValueError, match="batch size"):
        layer(c.expand(2, 4), r.expand(3, 4), a)
    x = cp.Variable(2)
    p = cp.Parameter(2)
    with pytest.raises(cp.error.DPPError, match="DPP"):  # cvxpy's own error type
        RobustLayer(cp.Problem(cp.Minimize(cp.multiply(p, p) @ x), [x >= 0, x <= 1]), [p], [x])
    with pytest.raises(ValueError, match="backend"):
        RobustLayer(cp.Problem(cp.Minimize(p @ x), [x >= 0, x <= 1]), [p], [x], backend="nope")


def test_unbatched_value_is_scalar():
    layer, _ = _box_layer()
    res = layer(*_inputs())
    assert res.value.ndim == 0 and res.solution[0].shape == (4,)
    assert np.isfinite(float(res.value))


def test_every_backend_agrees_and_cvxpylayers_solve_only_path_accepts_mode():
    layer, rp = _box_layer()
    c, r, a = _inputs(seed=4)
    ref = layer(c, r, a)
    for backend, args in (("conic", {}), ("conic", {"solve_method": "SCS"}),
                          ("cvxpylayers", {}),
                          ("cvxpylayers", {"solve_method": "Clarabel", "tol_gap_abs": 1e-10,
                                           "tol_gap_rel": 1e-10, "tol_feas": 1e-10})):
        other = RobustLayer.from_robust(rp, variables=[layer.variables_[0]], backend=backend,
                                        solver_args=args)
        out = other(c, r, a)
        assert bool(out.ok), (backend, args, other.last_failures)
        assert torch.allclose(out.solution[0], ref.solution[0], atol=1e-5), (backend, args)
        assert float(out.value) == pytest.approx(float(ref.value), abs=1e-5)
    clp = RobustLayer.from_robust(rp, variables=[layer.variables_[0]], backend="cvxpylayers")
    with torch.no_grad():
        dense = clp(c, r, a, solver_args={"mode": "dense"})
    assert torch.allclose(dense.solution[0], ref.solution[0], atol=1e-5)


def test_auto_backend_picks_qp_for_qps_and_conic_for_socps():
    layer, _ = _box_layer()
    assert layer.backend_name == "qp"
    x = cp.Variable(3)
    p = cp.Parameter(3)
    soc = cp.Problem(cp.Minimize(p @ x + cp.norm(x, 2)), [x >= -1, x <= 1])
    assert RobustLayer(soc, [p], [x]).backend_name == "conic"
    with pytest.raises(ValueError, match="second-order cones"):
        RobustLayer(soc, [p], [x], backend="qp")
    with pytest.raises(ValueError, match="smoothing"):
        RobustLayer(soc, [p], [x], backend="conic", smoothing=0.1)
    with pytest.raises(ValueError, match="mode='dense' only"):
        RobustLayer(soc, [p], [x], backend="conic", solver_args={"mode": "lsqr"})
    with pytest.raises(ValueError, match="residual_tol"):
        RobustLayer(soc, [p], [x], residual_tol=0.0)
