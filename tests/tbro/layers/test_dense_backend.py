"""The batched dense backend: values, solutions, duals and KKT-adjoint gradients equal the QP
backend's and finite differences (box-robust QP, smoothed LP, PICNN sets through the network),
edge shapes, failed members, dtypes and bad input."""

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import PICNN, PICNNSet, RobustLayer, robust_counterpart
from tbro.errors import UnsupportedProblemError


def _loss_and_grads(layer, ins, w):
    leaves = [t.clone().requires_grad_(True) for t in ins]
    out = layer(*leaves)
    assert out.ok.all(), layer.last_failures
    loss = out.value.sum() + (w * out.solution[0]).sum()
    return out, torch.autograd.grad(loss, leaves)


def test_values_solutions_and_gradients_equal_the_qp_backend_and_finite_differences(
    box_robust_qp, box_robust_qp_inputs,
):
    rp, x, _ = box_robust_qp
    ins = box_robust_qp_inputs
    w = torch.randn(3, 6, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    dense = RobustLayer.from_robust(rp, variables=[x], backend="dense")
    qp = RobustLayer.from_robust(rp, variables=[x], backend="qp")
    od, gd = _loss_and_grads(dense, ins, w)
    oq, gq = _loss_and_grads(qp, ins, w)
    assert torch.allclose(od.value, oq.value, rtol=1e-8, atol=1e-8)
    assert torch.allclose(od.solution[0], oq.solution[0], atol=1e-6)
    for a, b in zip(gd, gq, strict=True):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-6)
    sol = od.solution[0]  # some bounds are active: the active set is exercised
    assert bool(((sol - 0.8).abs() < 1e-7).any() | ((sol + 0.3).abs() < 1e-7).any())
    gen, h = torch.Generator().manual_seed(4), 1e-6
    for _ in range(3):
        dirs = [torch.randn(t.shape, generator=gen, dtype=torch.float64) for t in ins]
        dirs[1] = dirs[1] * 0.05

        def f(s: float, dirs=dirs) -> float:
            with torch.no_grad():
                out = dense(*[t + s * d for t, d in zip(ins, dirs, strict=True)])
            return float(out.value.sum() + (w * out.solution[0]).sum())

        an = sum(float((g * d).sum()) for g, d in zip(gd, dirs, strict=True))
        assert an == pytest.approx((f(h) - f(-h)) / (2 * h), rel=1e-5, abs=1e-6)


def test_smoothed_lp_gradients_equal_finite_differences():
    n = 5
    x, c = cp.Variable(n), cp.Parameter(n)
    lp = cp.Problem(cp.Minimize(c @ x), [cp.sum(x) == 1, x >= 0])
    cv = torch.tensor([[0.3, 0.1, 0.5, 0.2, 0.4]], dtype=torch.float64)
    layer = RobustLayer(lp, [c], [x], backend="dense", smoothing=0.5)
    ref = RobustLayer(lp, [c], [x], backend="qp", smoothing=0.5)
    wv = torch.tensor([1.0, -2.0, 0.5, 0.0, 1.5], dtype=torch.float64)
    cc = cv.clone().requires_grad_(True)
    (layer(cc).solution[0][0] @ wv).backward()
    assert cc.grad.abs().max() > 1e-2
    assert torch.allclose(layer(cv).value, ref(cv).value, atol=1e-9)
    h = 1e-6
    for i in range(n):
        e = torch.zeros_like(cv)
        e[0, i] = h
        with torch.no_grad():
            fd = (layer(cv + e).solution[0][0] @ wv - layer(cv - e).solution[0][0] @ wv) / (2 * h)
        assert float(cc.grad[0, i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("case", ["unconstrained", "equality_only", "matrix_variable_maximize"])
def test_edge_shapes_agree_with_the_qp_backend(case, assert_edge_shape_agrees):
    assert_edge_shape_agrees(case, "dense", "qp")


def test_failed_members_are_nan_with_a_reason_and_the_others_unchanged():
    rng = np.random.default_rng(5)
    n, m = 12, 6
    g_mat = rng.normal(size=(m, n))
    x, c, h = cp.Variable(n), cp.Parameter(n), cp.Parameter(m)
    lp = cp.Problem(cp.Minimize(c @ x), [g_mat @ x <= h, cp.sum(x) == 3, x >= 0, x <= 1])
    cv = torch.tensor(rng.normal(size=(3, n)))
    hv = torch.tensor(1.0 + rng.random((3, m)))
    hv[1] = -100.0  # infeasible
    dense = RobustLayer(lp, [c, h], [x], backend="dense", smoothing=1e-3)
    out = dense(cv, hv)
    assert out.ok.tolist() == [True, False, True]
    assert torch.isnan(out.solution[0][1]).all() and torch.isnan(out.value[1])
    assert len(dense.last_failures) == 1 and "member 1" in dense.last_failures[0]
    ref = RobustLayer(lp, [c, h], [x], backend="qp", smoothing=1e-3)(cv, hv)
    keep = torch.tensor([0, 2])
    assert torch.allclose(out.value[keep], ref.value[keep], atol=1e-8)
    cc = cv.clone().requires_grad_(True)
    dense(cc, hv).value[keep].sum().backward()
    assert torch.isfinite(cc.grad).all() and bool((cc.grad[1] == 0).all())


def test_picnn_set_gradients_through_the_network_equal_the_qp_backend():
    """A PICNN sublevel set (its exact lift) in a robust QP: the gradient with respect to the
    network's parameters equals the QP backend's and finite differences."""
    torch.manual_seed(0)
    n, xd = 4, 3
    net = PICNN(xd, n, hidden=6, n_layers=2, y_in_output=False, eps=0.5).double()
    z, u = cp.Variable(n), cp.Parameter(n)
    nominal = cp.Problem(cp.Minimize(u @ z + cp.sum_squares(z)), [z >= -1, z <= 1, cp.sum(z) == 0.5])
    feats = torch.randn(3, xd, dtype=torch.float64)
    with torch.no_grad():
        q = net(feats, torch.zeros(3, n, dtype=torch.float64)) + 0.05
    lift = net.lift(feats, q)
    uset = PICNNSet(n, lift.n_rows, lift.n_aux, compact=True)
    rp = robust_counterpart(nominal, u, uset)

    def loss(backend: str) -> torch.Tensor:
        lf = net.lift(feats, q)
        out = RobustLayer.from_robust(rp, variables=[z], backend=backend)(lf.A, lf.b)
        assert out.ok.all()
        return out.value.sum() + out.solution[0][:, 0].sum()

    params = [p for p in net.parameters() if p.requires_grad]
    params = [p for p in params if torch.autograd.grad(net.lift(feats, q).A.sum() + net.lift(
        feats, q).b.sum(), p, allow_unused=True)[0] is not None]
    gd = torch.autograd.grad(loss("dense"), params)
    gq = torch.autograd.grad(loss("qp"), params)
    for a, b in zip(gd, gq, strict=True):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-7)
    assert max(float(g.abs().max()) for g in gd) > 1e-3
    p, h = params[0], 1e-6
    with torch.no_grad():
        for idx in [(0, 0), (1, 1)]:
            old = float(p[idx])
            p[idx] = old + h
            fp = float(loss("dense"))
            p[idx] = old - h
            fm = float(loss("dense"))
            p[idx] = old
            assert float(gd[0][idx]) == pytest.approx((fp - fm) / (2 * h), rel=1e-4, abs=1e-7)


def test_float32_in_float32_out_and_bad_input_raises(box_robust_qp, box_robust_qp_inputs):
    rp, x, _ = box_robust_qp
    ins = [t.float() for t in box_robust_qp_inputs]
    layer = RobustLayer.from_robust(rp, variables=[x], backend="dense")
    out = layer(*ins)
    assert out.value.dtype == torch.float32 and out.solution[0].dtype == torch.float32
    with pytest.raises(ValueError, match="bogus"):
        RobustLayer.from_robust(rp, variables=[x], backend="dense", solver_args={"bogus": 1})
    with pytest.raises(ValueError, match="max_iter"):
        layer(*ins, solver_args={"max_iter": 0})
    y, t = cp.Variable(2), cp.Parameter(2)
    soc = cp.Problem(cp.Minimize(cp.norm(y - t, 2)))
    with pytest.raises(UnsupportedProblemError, match="'dense' backend takes LP/QP"):
        RobustLayer(soc, [t], [y], backend="dense")


def test_ambiguous_active_sets_are_polished_as_in_the_qp_backend():
    """``min ½‖x‖² + qᵀx s.t. x ≤ b`` (q = (−2, −1, 1, −3), b = (1, 5, 0, 3)): x* = (1, 1, −1, 3),
    rows 0 and 3 active. Member 0 reports ambiguous (dual, slack) pairs that "dual > slack"
    gets wrong (rows 0 / 1); polishing settles them, and the adjoint then gives the true
    ∂(1ᵀx*)/∂q = −(0, 1, 1, 0) (the plain rule would give −(1, 0, 1, 0)). Member 1 reports
    clear pairs (kept as they are, even where wrong); member 2 failed (not polished)."""
    from tbro.layers.dense_backend import _adjoint, active_sets

    P = torch.eye(4, dtype=torch.float64).expand(3, 4, 4)
    A = P.clone()
    b = torch.tensor([1.0, 5.0, 0.0, 3.0], dtype=torch.float64).expand(3, 4)
    q = torch.tensor([-2.0, -1.0, 1.0, -3.0], dtype=torch.float64).expand(3, 4)
    x = torch.tensor([1.0, 1.0, -1.0, 3.0], dtype=torch.float64).expand(3, 4)
    z = torch.tensor([[2e-6, 3e-5, 1e-12, 1.0], [1e-12, 1.0, 1e-12, 1.0],
                      [2e-6, 3e-5, 1e-12, 1.0]], dtype=torch.float64)
    s = torch.tensor([[1e-5, 1e-6, 1.0, 1e-12], [1.0, 1e-12, 1.0, 1e-12],
                      [1e-5, 1e-6, 1.0, 1e-12]], dtype=torch.float64)
    ok = torch.tensor([True, True, False])
    active, notes = active_sets(P, q, A, b, z, s, 0, ok)
    assert notes == []
    assert active.tolist() == [[True, False, False, True], [False, True, False, True],
                               [False, True, False, True]]
    _, gq, _, _, _ = _adjoint(P, A, x, z, active, torch.ones(3, 4, dtype=torch.float64))
    assert torch.allclose(gq[0], -torch.tensor([0.0, 1.0, 1.0, 0.0], dtype=torch.float64))
    assert torch.allclose(gq[1], -torch.tensor([1.0, 0.0, 1.0, 0.0], dtype=torch.float64))
