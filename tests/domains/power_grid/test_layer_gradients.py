"""Gradients of the real robust layers (storage box / ellipsoid / PICNN, feeder box / PICNN) from
the default backend equal central finite differences and cvxpylayers' exact dense reference.

Directions: straight lines in (centre, radius) / (mean, L), and for PICNN sets the network's
input and level (see ``LayerCase.path``). Measured with ``python benchmarks/layer_speed.py``'s
accuracy table: QP cases agree with FD to ≤ 1e-6; the SOCP (ellipsoid) case's FD is limited to
≈ 2e-3 by the conic solve's accuracy, so there the dense reference is the check (≤ 1e-5).

Seeds: the feeder PICNN case uses seed 3. At seeds 0 and 1 a random PICNN lift puts a member
next to an active-set change (one inequality with dual ≈ slack ≈ 1e-4): there our KKT adjoint
and diffcp's dense adjoint agree with each other (−16.6706 vs −16.6706) while central FD gives
−16.37 — the derivative is exact at the point, the function bends sharply within the FD step.

IEEE-13 (price × load × PV product sets, soft voltage rows; the case's ``reg`` = 100): the slack
rows make the LP nearly degenerate, so kinks sit close to many points and FD needs h = 1e-6.
Measured relative error of ours against central FD at h = 1e-6: box seeds 0 / 1: 2.1e-5 / 3.6e-7;
PICNN seeds 0-5: 2.6e-4, 1.2e-6, 3.2e-5, 9.4e-6, 4.7e-4, 1.7e-4 (best of h = 1e-5, 3e-6). At
seeds 3 and 4 our KKT adjoint was 0.2-0.3 % off the dense cvxpylayers reference (4212.89 vs
4221.69, -1264.06 vs -1267.98): PIQP left an inequality with dual and slack both small, and
"dual > slack" put it in the wrong active set. The backend now settles such ambiguous rows by
polishing (``qp_backend.settle_active_set``) and equals the reference there (the last test).
The FD test uses seed 1 of each.
"""

import pytest
import torch

from tbro_domains.power_grid.layer_cases import CASES

QP_CASES = ["storage_box", "storage_picnn", "grid_box", "grid_picnn", "ieee13_box", "ieee13_picnn"]


#: (seed, FD step) per case where not (0, 1e-5); see the module docstring
FD_SETTINGS = {"grid_picnn": (3, 1e-5), "ieee13_box": (1, 1e-6), "ieee13_picnn": (1, 1e-6)}


@pytest.mark.parametrize("name", QP_CASES)
def test_qp_layer_gradient_equals_finite_differences(name):
    seed, h = FD_SETTINGS.get(name, (0, 1e-5))
    case = CASES[name](batch=3, seed=seed)
    layer = case.build()
    assert layer.backend_name == "qp"
    an = case.directional(layer)
    fd = case.finite_difference(layer, h)
    assert abs(an) > 1e-2  # an informative direction
    assert an == pytest.approx(fd, rel=1e-4)


@pytest.mark.parametrize("name", [*QP_CASES, "storage_ellipsoid"])
def test_default_backend_equals_the_dense_cvxpylayers_reference(name):
    case = CASES[name](batch=2, seed=1)
    default, ref = case.build(), case.build(backend="cvxpylayers")
    out, out_r = default(*case.inputs), ref(*case.inputs)
    assert out.ok.all() and out_r.ok.all(), (default.last_failures, ref.last_failures)
    assert torch.allclose(out.value, out_r.value, rtol=1e-6, atol=1e-6)
    assert case.directional(default) == pytest.approx(case.directional(ref), rel=1e-4)


def test_ellipsoid_layer_gradient_within_the_fd_limit_of_the_conic_solve():
    case = CASES["storage_ellipsoid"](batch=3, seed=0)
    layer = case.build()
    assert layer.backend_name == "conic"
    assert case.directional(layer) == pytest.approx(case.finite_difference(layer, 1e-3), rel=5e-3)


def test_stored_zeros_are_dropped_before_the_solve_and_every_gradient_is_kept(monkeypatch):
    """The PICNN lift is a dense cvxpy Parameter but sparse in value: the QP backend hands the
    solver only the non-zero values (storage PICNN, hidden 64: 54,416 stored entries, ~6,300
    values), and the gradients — for the zero entries too — equal those of the solve with the
    stored zeros kept, and finite differences."""
    from tbro.layers import qp_backend

    case = CASES["storage_picnn"](batch=2, seed=0, hidden=64)
    layer = case.build(backend="qp")
    seen = []
    solve = layer.backend.solve_member

    def record(solver, settings, p, q, a, b):
        seen.append((a.nnz, int((a.data != 0).sum())))
        return solve(solver, settings, p, q, a, b)

    monkeypatch.setattr(layer.backend, "solve_member", record)

    def grads():
        leaves = [t.clone().requires_grad_(True) for t in case.inputs]
        out = layer(*leaves)
        assert out.ok.all(), layer.last_failures
        return torch.autograd.grad(case.loss(out), leaves)

    dropped = grads()
    structural = layer.backend.canon.A_rows.size
    assert all(nnz == nonzero for nnz, nonzero in seen)  # no stored zeros reach the solver
    assert all(nnz < 0.2 * structural for nnz, _ in seen)
    seen.clear()
    monkeypatch.setattr(qp_backend, "drop_explicit_zeros", lambda *m: None)
    kept = grads()
    assert all(nnz >= structural - 100 for nnz, _ in seen)  # (structural zeros of [A|b] aside)
    monkeypatch.undo()
    for g_d, g_k in zip(dropped, kept, strict=True):
        assert torch.allclose(g_d, g_k, rtol=1e-7, atol=1e-9 * float(g_k.abs().max()))
    zero = case.inputs[0] == 0
    assert bool((dropped[0][zero] != 0).any())  # entries that are zero still get a gradient
    assert case.directional(layer) == pytest.approx(case.finite_difference(layer, 1e-5), rel=1e-4)


def test_finite_difference_refuses_a_non_positive_step():
    case = CASES["storage_box"](batch=1)
    with pytest.raises(ValueError, match="h must be positive"):
        case.finite_difference(case.build(), 0.0)


#: the dense cvxpylayers reference of ``CASES["ieee13_picnn"](batch=3, seed=s).directional`` (diffcp's
#: exact adjoint, computed with ``case.build(backend="cvxpylayers")``; ~5 min per seed here, so
#: not recomputed in the suite)
IEEE13_PICNN_REFERENCE = {3: 4221.6857, 4: -1267.9780}


@pytest.mark.parametrize("seed", [3, 4])
def test_ieee13_picnn_ambiguous_active_set_is_settled_to_the_reference_gradient(seed, monkeypatch):
    """IEEE-13 PICNN seeds 3 and 4: PIQP leaves an inequality with dual 1.2e-4 / slack 3.7e-6
    (seed 3; 1.2e-3 / 1.0e-6 at seed 4), which "dual > slack" counts as active; the true set has
    it inactive. Polishing settles it: the gradient equals the dense cvxpylayers reference (it
    was 0.2-0.3 % off: 4212.89 and -1264.06), is the same whichever solver solved the QP (PIQP's
    and Clarabel's differed under the old rule: -1264.06 vs -1263.81 at seed 4) and at seed 3
    equals central FD (FD is not stable below 5e-4 at seed 4)."""
    from tbro.layers import qp_backend

    case = CASES["ieee13_picnn"](batch=3, seed=seed)
    layer = case.build()
    an = case.directional(layer)
    assert an == pytest.approx(IEEE13_PICNN_REFERENCE[seed], rel=1e-5)
    layer.backend.solver_args = {"solver": "clarabel"}
    assert case.directional(layer) == pytest.approx(an, rel=1e-6)
    layer.backend.solver_args = {}
    if seed == 3:
        assert an == pytest.approx(case.finite_difference(layer, 1e-5), rel=1e-4)
    monkeypatch.setattr(qp_backend, "AMBIGUOUS_RATIO", 1.0)  # no row is ambiguous: old rule
    assert abs(case.directional(layer) - an) > 1e-3 * abs(an)
