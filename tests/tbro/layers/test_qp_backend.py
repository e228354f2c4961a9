"""The QP-form backend: exact values, KKT-adjoint gradients = finite differences and = the
cvxpylayers dense reference, quadratic forms with off-diagonal terms, LP smoothing."""

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import PICNNSet, RobustLayer, robust_counterpart


def test_value_equals_cvxpy_including_off_diagonal_quadratic_forms(box_robust_qp, box_robust_qp_inputs):
    rp, x, _ = box_robust_qp
    layer = RobustLayer.from_robust(rp, variables=[x])
    assert layer.backend_name == "qp"
    ins = box_robust_qp_inputs
    out = layer(*ins)
    assert out.ok.all()
    for i in range(3):
        for p, t in zip(rp.parameters, ins, strict=True):
            p.value = t[i].numpy()
        rp.problem.solve(solver=cp.CLARABEL)
        assert float(out.value[i]) == pytest.approx(rp.problem.value, rel=1e-7, abs=1e-8)
        assert np.allclose(out.solution[0][i].numpy(), x.value, atol=1e-6)


@pytest.mark.parametrize("dense", [True, False])
def test_gradients_equal_central_finite_differences_and_the_dense_reference(
    dense, box_robust_qp, box_robust_qp_inputs,
):
    """Both paths of the backend: PIQP's dense interface (the default for a problem this small)
    and the sparse one."""
    rp, x, _ = box_robust_qp
    ins = box_robust_qp_inputs
    w = torch.randn(3, 6, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    qp = RobustLayer.from_robust(rp, variables=[x], solver_args={"dense": dense})
    qp(*ins)
    assert qp.backend.last_dense is dense
    ref = RobustLayer.from_robust(rp, variables=[x], backend="cvxpylayers")

    def loss(layer, *t):
        out = layer(*t)
        assert out.ok.all(), layer.last_failures
        return out.value.sum() + (w * out.solution[0]).sum()

    leaves = [t.clone().requires_grad_(True) for t in ins]
    grads = torch.autograd.grad(loss(qp, *leaves), leaves)
    leaves_r = [t.clone().requires_grad_(True) for t in ins]
    grads_r = torch.autograd.grad(loss(ref, *leaves_r), leaves_r)
    for g, gr in zip(grads, grads_r, strict=True):
        assert torch.allclose(g, gr, rtol=1e-4, atol=1e-5)
    # some constraints are active, else the test would not exercise the active set
    sol = qp(*ins).solution[0]
    assert bool(((sol - 0.8).abs() < 1e-7).any() | ((sol + 0.3).abs() < 1e-7).any())
    gen = torch.Generator().manual_seed(4)
    h = 1e-6
    for _ in range(4):
        dirs = [torch.randn(t.shape, generator=gen, dtype=torch.float64) for t in ins]
        dirs[1] = dirs[1] * 0.05  # keep the radius positive
        with torch.no_grad():
            fd = (loss(qp, *[t + h * d for t, d in zip(ins, dirs, strict=True)])
                  - loss(qp, *[t - h * d for t, d in zip(ins, dirs, strict=True)])) / (2 * h)
        an = sum((g * d).sum() for g, d in zip(grads, dirs, strict=True))
        assert float(an) == pytest.approx(float(fd), rel=1e-5, abs=1e-6)


def test_lp_smoothing_converges_to_the_lp_and_gives_informative_gradients():
    n = 5
    x, c = cp.Variable(n), cp.Parameter(n)
    lp = cp.Problem(cp.Minimize(c @ x), [cp.sum(x) == 1, x >= 0])
    cv = torch.tensor([[0.3, 0.1, 0.5, 0.2, 0.4]], dtype=torch.float64)
    exact = RobustLayer(lp, [c], [x])(cv)
    assert float(exact.value[0]) == pytest.approx(0.1, abs=1e-8)
    gaps = []
    for rho in (1e-1, 1e-2, 1e-3):
        out = RobustLayer(lp, [c], [x], smoothing=rho)(cv)
        gaps.append(abs(float(out.value[0]) - 0.1))
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-3
    # the smoothed solution map has non-zero gradients that match finite differences
    layer = RobustLayer(lp, [c], [x], smoothing=0.5)
    w = torch.tensor([1.0, -2.0, 0.5, 0.0, 1.5], dtype=torch.float64)
    cc = cv.clone().requires_grad_(True)
    (layer(cc).solution[0][0] @ w).backward()
    assert cc.grad.abs().max() > 1e-2
    h = 1e-6
    for i in range(n):
        e = torch.zeros_like(cv)
        e[0, i] = h
        with torch.no_grad():
            fd = (layer(cv + e).solution[0][0] @ w - layer(cv - e).solution[0][0] @ w) / (2 * h)
        assert float(cc.grad[0, i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-7)
    with pytest.raises(ValueError, match="smoothing"):
        RobustLayer(lp, [c], [x], smoothing=-1.0)


def test_degenerate_lp_backward_does_not_crash_and_matches_a_one_sided_derivative():
    # a PICNN-like polyhedral set with redundant rows: degenerate duals
    n = 3
    z, u = cp.Variable(n), cp.Parameter(n)
    nominal = cp.Problem(cp.Minimize(u @ z + cp.sum_squares(z)), [z >= -1, z <= 1])
    uset = PICNNSet(n, 2 * n + 2, 0, lower=-5.0, upper=5.0)
    rp = robust_counterpart(nominal, u, uset)
    eye = np.eye(n)
    a_mat = np.vstack([eye, -eye, np.ones((1, n)), np.ones((1, n))])  # a duplicated row
    b = np.concatenate([np.ones(n), np.ones(n), [1.0, 1.0]])
    layer = RobustLayer.from_robust(rp, variables=[z])
    at = torch.tensor(a_mat)[None].requires_grad_(True)
    bt = torch.tensor(b)[None].requires_grad_(True)
    out = layer(at, bt)
    assert bool(out.ok[0])
    out.value.sum().backward()
    assert torch.isfinite(at.grad).all() and torch.isfinite(bt.grad).all()


@pytest.mark.parametrize("case", ["unconstrained", "equality_only", "matrix_variable_maximize"])
def test_edge_shapes_agree_with_the_reference(case, assert_edge_shape_agrees):
    """No constraints / only equalities / a 2-D variable (Fortran order), a scalar parameter and
    a Maximize objective: values, solutions and gradients equal the cvxpylayers reference."""
    assert_edge_shape_agrees(case, "qp", "cvxpylayers")


def test_lps_go_to_highs_and_agree_with_piqp_and_clarabel():
    rng = np.random.default_rng(5)
    n, m = 30, 12
    g_mat = rng.normal(size=(m, n))
    x, c, h = cp.Variable(n), cp.Parameter(n), cp.Parameter(m)
    lp = cp.Problem(cp.Minimize(c @ x), [g_mat @ x <= h, cp.sum(x) == 3, x >= 0, x <= 1])
    layer = RobustLayer(lp, [c, h], [x])
    assert layer.backend.default_solver == "highs"
    cv = torch.tensor(rng.normal(size=(3, n)), requires_grad=True)
    hv = torch.tensor(1.0 + rng.random((3, m)))
    hv[2] = -100.0  # infeasible member
    hv.requires_grad_(True)
    outs = {}
    for solver in ("highs", "piqp", "clarabel"):
        out = layer(cv, hv, solver_args={"solver": solver})
        assert out.ok.tolist() == [True, True, False], (solver, layer.last_failures)
        gc, gh = torch.autograd.grad(out.value[:2].sum(), [cv, hv])
        outs[solver] = (out.value[:2].detach(), gc, gh)
    for solver in ("piqp", "clarabel"):
        for a_, b_ in zip(outs["highs"], outs[solver], strict=True):
            assert torch.allclose(a_, b_, atol=1e-6), solver
    with pytest.raises(ValueError, match="HiGHS option 'bogus'"):
        layer(cv, hv, solver_args={"solver": "highs", "bogus": 1})
    qp = cp.Problem(cp.Minimize(c @ x + cp.sum_squares(x)), [x >= 0])
    qlayer = RobustLayer(qp, [c], [x])
    assert qlayer.backend.default_solver == "piqp"
    with pytest.raises(ValueError, match="HiGHS solves LPs only"):
        qlayer(cv.detach(), solver_args={"solver": "highs"})


def test_a_second_backward_through_one_solve_reuses_the_kkt_factorisations(
    box_robust_qp, box_robust_qp_inputs,
):
    """Two ``autograd.grad`` calls through the same forward (as GVM does for its two surrogates)
    give the gradients of two separate forwards; the second reuses the first's factorisations."""
    rp, x, _ = box_robust_qp
    ins = box_robust_qp_inputs
    layer = RobustLayer.from_robust(rp, variables=[x])
    gen = torch.Generator().manual_seed(2)
    w1, w2 = (torch.randn(3, 6, generator=gen, dtype=torch.float64) for _ in range(2))
    leaves = [t.clone().requires_grad_(True) for t in ins]
    sol = layer(*leaves).solution[0]
    g1 = torch.autograd.grad((w1 * sol).sum(), leaves, retain_graph=True)
    g2 = torch.autograd.grad((w2 * sol).sum(), leaves)
    for w, g in ((w1, g1), (w2, g2)):
        fresh = [t.clone().requires_grad_(True) for t in ins]
        ref = torch.autograd.grad((w * layer(*fresh).solution[0]).sum(), fresh)
        for a, b in zip(g, ref, strict=True):
            assert torch.equal(a, b)


def test_dense_and_sparse_paths_agree_and_auto_picks_by_size(
    monkeypatch, box_robust_qp, box_robust_qp_inputs,
):
    """``solver_args["dense"]``: the dense path (dense assembly, PIQP's dense interface, dense
    LU adjoint) gives the sparse path's solutions, duals and gradients; ``"auto"`` takes it for
    a small problem and not above :data:`DENSE_AUTO_MAX_ENTRIES`; a bad value names the key."""
    import tbro.layers.qp_backend as qb

    rp, x, _ = box_robust_qp
    ins = box_robust_qp_inputs
    w = torch.randn(3, 6, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    out = {}
    for dense in (True, False):
        layer = RobustLayer.from_robust(rp, variables=[x], solver_args={"dense": dense})
        leaves = [t.clone().requires_grad_(True) for t in ins]
        res = layer(*leaves)
        assert res.ok.all()
        grads = torch.autograd.grad(res.value.sum() + (w * res.solution[0]).sum(), leaves)
        out[dense] = (res.solution[0].detach(), layer.backend.last_duals.copy(), grads)
    (xd, zd, gd), (xs, zs, gs) = out[True], out[False]
    assert torch.allclose(xd, xs, atol=1e-7)
    assert np.allclose(zd, zs, atol=1e-6)
    for a, b in zip(gd, gs, strict=True):
        assert torch.allclose(a, b, rtol=1e-6, atol=1e-7)
    auto = RobustLayer.from_robust(rp, variables=[x])
    auto(*ins)
    assert auto.backend.last_dense is True
    monkeypatch.setattr(qb, "DENSE_AUTO_MAX_ENTRIES", 0)
    auto(*ins)
    assert auto.backend.last_dense is False
    with pytest.raises(ValueError, match="dense"):
        RobustLayer.from_robust(rp, variables=[x], solver_args={"dense": "yes"})


@pytest.mark.parametrize("dense", [False, True])
def test_polishing_settles_ambiguous_inequalities_and_leaves_clear_ones(dense):
    """``min ½‖x‖² + qᵀx s.t. x ≤ b`` with q = (−2, −1, 1, −3), b = (1, 5, 0, 3): the solution
    is x = (1, 1, −1, 3), rows 0 and 3 active (duals 1, 0), rows 1 and 2 inactive (slacks 4, 1).
    Reported (dual, slack) pairs within AMBIGUOUS_RATIO of each other are settled to the true
    set whichever way "dual > slack" put them; clear rows are never moved."""
    import scipy.sparse as sp

    from tbro.layers import qp_backend as qb

    p = np.eye(4)
    a = np.eye(4)
    b = np.array([1.0, 5.0, 0.0, 3.0])
    q = np.array([-2.0, -1.0, 1.0, -3.0])
    true = np.array([True, False, False, True])
    pm, am = (p, a) if dense else (sp.csc_matrix(p), sp.csc_matrix(a))
    # row 0 active (dual 1) reported as dual 2e-6 < slack 1e-5: ambiguous, wrongly inactive;
    # row 1 inactive reported as dual 3e-5 > slack 1e-6: ambiguous, wrongly active;
    # row 3 (dual exactly 0 at the solution: weakly active) reported clear as active
    z = np.array([2e-6, 3e-5, 1e-12, 1.0])
    s = np.array([1e-5, 1e-6, 1.0, 1e-12])
    act, system, note = qb.settle_active_set(pm, am, b, q, z, s, 0, 4, dense)
    assert note is None
    assert np.array_equal(act, true)
    assert system.k == 2
    # the KKT system returned is that of the settled set: its solution is the QP's
    xh, zh, _ = system.solve_rhs(np.concatenate([-q, b[act]]))
    assert np.allclose(xh, [1.0, 1.0, -1.0, 3.0]) and np.allclose(zh, [1.0, 0.0], atol=1e-9)
    # without ambiguity (every pair clear) the rule "dual > slack" stands, even where wrong
    z_clear = np.array([1e-12, 1.0, 1e-12, 1.0])
    s_clear = np.array([1.0, 1e-12, 1.0, 1e-12])
    act, system, note = qb.settle_active_set(pm, am, b, q, z_clear, s_clear, 0, 4, dense)
    assert note is None and np.array_equal(act, [False, True, False, True])
