"""The robust search planner: the LP value is the game value (checked independently), the fast
solver agrees with the builder's LP through cvxpylayers, the plan is a best response where the
set is one point, and the smoothing converges to the LP."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import tbro
from tbro_domains.navigation.path_library import STAY, PathLibrary
from tbro_domains.navigation.planner import (
    FOUND,
    NominalPlanner,
    SearchPlanner,
    stack_lifts,
)


def picnn_instance(lib: PathLibrary, n: int, batch: int, seed: int, margin: float = 1e-2,
                   hidden: int = 8):
    """A PICNN over location distributions and, per member and target, the lift of its set
    ``{m : g(x, m) ≤ g(x, m0) + margin}`` around a random distribution m0 (so it is non-empty)."""
    torch.manual_seed(seed)
    net = tbro.PICNN(x_dim=3, y_dim=lib.V, hidden=hidden, n_layers=2).double()
    x = torch.randn(batch * n, 3, dtype=torch.float64)
    m0 = torch.softmax(3 * torch.randn(batch * n, lib.V, dtype=torch.float64), -1)
    with torch.no_grad():
        q = net(x, m0) + margin
    return net, x, q


def lifts(net, x, q, batch, n):
    lift = net.lift(x, q)
    return (lift.A.view(batch, n, *lift.A.shape[1:]), lift.b.view(batch, n, -1))


def game_value(lib: PathLibrary, A, b, lam, c) -> float:
    """Σ_i max_{m ∈ Ω_i} (Wᵀλ)ᵀ m + cᵀλ, each inner max solved directly (primal LP, Clarabel)."""
    z = lib.W.T @ lam
    total = float(c @ lam)
    for i in range(A.shape[0]):
        st = tbro.PICNNSet(lib.V, A.shape[1], A.shape[2] - lib.V, simplex=True)
        total += st.primal_max(z, A[i], b[i])[0]
    return total


@pytest.mark.parametrize("backend", ["game", "qp"])
def test_value_is_the_game_value(backend):
    lib = PathLibrary(3, 4, gamma=0.95)
    n, B = 2, 3
    net, x, q = picnn_instance(lib, n, B, seed=0)
    A, b = lifts(net, x, q, B, n)
    planner = SearchPlanner.from_picnn(lib, net, backend=backend)
    plan = planner(A.detach(), b.detach())
    assert bool(plan.ok.all())
    W = lib.W
    for j in range(B):
        lam = plan.lam[j].numpy()
        assert lam.min() >= -1e-9 and lam.sum() == pytest.approx(1.0, abs=1e-9)
        c = np.zeros(lib.K)
        # the inner max for the returned plan, solved per target by a direct LP
        assert game_value(lib, A[j].detach().numpy(), b[j].detach().numpy(), lam, c) == \
            pytest.approx(float(plan.value[j]), rel=1e-6, abs=1e-7)
        # nature's worst case: in its set, and no pure path of the library does better against it
        m = plan.beliefs[j].numpy()
        for i in range(n):
            st = tbro.PICNNSet(lib.V, A.shape[2], A.shape[3] - lib.V, simplex=True)
            assert st.contains(m[i], A[j, i].detach().numpy(), b[j, i].detach().numpy(),
                               tol=1e-6)
        J = W @ m.sum(0) + c
        assert J.min() == pytest.approx(float(plan.value[j]), rel=1e-7, abs=1e-8)
        # the plan only mixes best responses to m*
        assert np.all(J[lam > 1e-7] <= J.min() + 1e-6)


def test_action_probabilities_are_distributions():
    lib = PathLibrary(5, 4)
    net, x, q = picnn_instance(lib, 2, 4, seed=1)
    A, b = lifts(net, x, q, 4, 2)
    plan = SearchPlanner.from_picnn(lib, net)(A.detach(), b.detach())
    pi = plan.action_probs()
    assert torch.allclose(pi.sum(1), torch.ones(4, dtype=pi.dtype))
    assert bool((pi >= -1e-12).all())
    pi_net = torch.softmax(torch.randn(4, 4, dtype=torch.float64), 1)
    mixed = plan.action_probs(pi_net)
    assert torch.allclose(mixed.sum(1), torch.ones(4, dtype=pi.dtype))
    stay = plan.move_probs[:, STAY]
    # the stay mass not spent on FOUND goes to the network's policy
    assert torch.allclose(mixed - pi_net * stay.unsqueeze(1) * (~plan.found).unsqueeze(1),
                          plan.action_probs(torch.zeros(4, 4, dtype=torch.float64)))


def point_lift(m0: np.ndarray):
    """An exact polyhedral set with one point: ``m ≤ m0`` and ``−m ≤ −m0`` (no aux columns)."""
    V = m0.size
    A = np.vstack([np.eye(V), -np.eye(V)])
    b = np.concatenate([m0, -m0])
    return torch.as_tensor(A), torch.as_tensor(b)


@pytest.mark.parametrize("variant", ["u_mon", "s_mon_star"])
def test_point_set_gives_the_enumerated_best_response(variant):
    lib = PathLibrary(5, 4, gamma=0.9)
    rng = np.random.default_rng(4)
    n = 1 if variant != "u_mon" else 2
    m0 = rng.dirichlet(np.full(lib.V, 0.3), size=n)
    A, b = zip(*(point_lift(m) for m in m0), strict=True)
    A = torch.stack(A).unsqueeze(0)
    b = torch.stack(b).unsqueeze(0)
    planner = SearchPlanner(lib, n_rows=2 * lib.V, n_aux=0, variant=variant)
    plan = planner(A, b)
    c = lib.path_costs(kappa=planner.kappa)
    J = lib.W @ m0.sum(0) + c
    assert float(plan.value[0]) == pytest.approx(J.min(), rel=1e-9)
    best = np.flatnonzero(J <= J.min() + 1e-9)
    assert plan.lam[0, best].sum() == pytest.approx(1.0, abs=1e-8)
    nominal = NominalPlanner(lib, variant=variant)(torch.as_tensor(m0).unsqueeze(0))
    assert float(nominal.value[0]) == pytest.approx(J.min(), rel=1e-12)
    assert torch.allclose(nominal.lam[0, best].sum(), torch.tensor(1.0, dtype=torch.float64))


def grads_wrt_picnn(planner, net, x, q, B, n):
    net.zero_grad()
    A, b = lifts(net, x, q, B, n)
    plan = planner(A, b)
    torch.nan_to_num(plan.value).sum().backward()
    g = torch.cat([p.grad.flatten() for p in net.parameters()])
    return plan, g


@pytest.mark.parametrize("seed", [2, 6, 7])
def test_fast_solver_agrees_with_cvxpylayers_on_values_and_gradients(seed):
    """Values and gradients w.r.t. the PICNN's parameters: the row-generation solver, the
    builder's LP through the "qp" backend and through cvxpylayers (float64), with an empty set
    in the batch (NaN, ok = False, zero gradient)."""
    lib = PathLibrary(3, 4, gamma=0.95)
    n, B = 2, 3
    net, x, q = picnn_instance(lib, n, B, seed=seed)
    q = q.clone()
    q[-2:] = -1e6  # the last member's sets are empty
    out = {}
    for backend in ("game", "qp", "cvxpylayers"):
        planner = SearchPlanner.from_picnn(lib, net, backend=backend)
        out[backend] = grads_wrt_picnn(planner, net, x, q, B, n)
    ref_plan, ref_g = out["cvxpylayers"]
    assert ref_plan.ok.tolist() == [True, True, False]
    assert float(ref_g.abs().max()) > 1.0  # the sets bind: the gradient is not trivially zero
    for backend in ("game", "qp"):
        plan, g = out[backend]
        assert plan.ok.tolist() == [True, True, False]
        assert bool(torch.isnan(plan.value[2])) and bool(torch.isnan(plan.lam[2]).all())
        assert torch.allclose(plan.value[:2], ref_plan.value[:2], rtol=1e-5, atol=0)
        assert float((g - ref_g).abs().max() / ref_g.abs().max()) <= 1e-5
    # and the fast solver's value gradient is the qp backend's KKT adjoint to rounding
    assert float((out["game"][1] - out["qp"][1]).abs().max()) <= 1e-9 * float(
        out["qp"][1].abs().max())


def test_value_gradient_matches_finite_differences_on_b():
    lib = PathLibrary(3, 4)
    net, x, q = picnn_instance(lib, 1, 1, seed=5)
    A, b = lifts(net, x, q, 1, 1)
    A, b = A.detach(), b.detach().clone().requires_grad_(True)
    planner = SearchPlanner.from_picnn(lib, net)
    planner(A, b).value.sum().backward()
    h = 1e-6
    for r in range(b.shape[-1]):
        e = torch.zeros_like(b)
        e[..., r] = h
        fd = (planner(A, b.detach() + e).value - planner(A, b.detach() - e).value) / (2 * h)
        assert float(fd) == pytest.approx(float(b.grad[..., r]), abs=1e-6)


def test_smoothing_converges_to_the_lp_and_is_differentiable():
    lib = PathLibrary(3, 4)
    net, x, q = picnn_instance(lib, 1, 1, seed=6)
    A, b = lifts(net, x, q, 1, 1)
    A, b = A.detach(), b.detach()
    exact = float(SearchPlanner.from_picnn(lib, net)(A, b).value)
    gaps = []
    for rho in (1e-1, 1e-2, 1e-3, 1e-4, 1e-5):
        v = float(SearchPlanner.from_picnn(lib, net, backend="qp", temperature=rho)(A, b).value)
        gaps.append(abs(v - exact))
    # O(ρ): the gap shrinks by about 10× per decade of ρ down to the floor of the certificate's
    # ε-smoothing (O(ε‖ξ‖²), ~2e-5 here)
    assert all(g2 < 0.2 * g1 for g1, g2 in zip(gaps[:3], gaps[1:3], strict=False))
    assert gaps[-1] < 5e-5
    # the smoothed plan's action distribution has a gradient, equal to finite differences
    planner = SearchPlanner.from_picnn(lib, net, backend="qp", temperature=1e-1)
    weights = torch.linspace(0.0, 1.0, 4, dtype=torch.float64)
    bb = b.clone().requires_grad_(True)
    (planner(A, bb).action_probs() @ weights).sum().backward()
    assert float(bb.grad.abs().max()) > 0
    h = 1e-5
    for r in range(0, b.shape[-1], 4):
        e = torch.zeros_like(b)
        e[..., r] = h
        f = lambda bv: float((planner(A, bv).action_probs() @ weights).sum())  # noqa: E731
        fd = (f(b + e) - f(b - e)) / (2 * h)
        assert fd == pytest.approx(float(bb.grad[..., r]), abs=1e-5)


def test_found_when_the_belief_is_within_the_success_radius():
    lib = PathLibrary(3, 3)
    m = np.zeros(lib.V)
    m[lib.centre] = 1.0  # the target is in the agent's cell
    A, b = point_lift(m)
    planner = SearchPlanner(lib, n_rows=2 * lib.V, n_aux=0, variant="s_mon_star",
                            success_radius=0)
    plan = planner(A[None, None], b[None, None])
    # every path detects it at once; only the length price differs, so the plan stays: FOUND
    assert bool(plan.found[0]) and float(plan.move_probs[0, STAY]) == pytest.approx(1.0)
    assert float(plan.action_probs()[0, FOUND]) == pytest.approx(1.0)
    far = np.zeros(lib.V)
    far[0] = 1.0
    A, b = point_lift(far)
    plan = planner(A[None, None], b[None, None])
    assert not bool(plan.found[0]) and float(plan.action_probs()[0, FOUND]) == 0.0


def test_warm_start_gives_the_same_plan_value():
    lib = PathLibrary(5, 4)
    net, x, q = picnn_instance(lib, 2, 2, seed=7)
    A, b = lifts(net, x, q, 2, 2)
    A, b = A.detach(), b.detach()
    planner = SearchPlanner.from_picnn(lib, net, solver_args={"initial": 4, "add": 4})
    cold = planner(A, b)
    rounds = planner.solver(2).last_iterations
    for start in (planner.last_warm, planner.last_active):  # rows and basis, or rows only
        warm = planner(A, b, warm=start)
        assert torch.allclose(cold.value, warm.value, rtol=1e-10)
        assert planner.solver(2).last_iterations == [1, 1]  # the previous rows certify at once
    assert max(rounds) > 1
    # a perturbed instance from the previous basis: still the exact value
    b2 = b + 1e-3
    ref = SearchPlanner.from_picnn(lib, net)(A, b2)
    again = planner(A, b2, warm=planner.last_warm)
    assert torch.allclose(ref.value, again.value, rtol=1e-9)


def test_blocked_cells_are_avoided():
    lib = PathLibrary(3, 2)
    m = np.full(lib.V, 1.0 / lib.V)
    A, b = point_lift(m)
    blocked = torch.zeros(1, lib.V, dtype=torch.float64)
    blocked[0, 1] = 1.0  # the cell ahead
    planner = SearchPlanner(lib, n_rows=2 * lib.V, n_aux=0, block_penalty=100.0)
    plan = planner(A[None, None], b[None, None], blocked=blocked)
    enters = torch.as_tensor(lib.visits[:, 1].toarray().ravel() > 0)
    assert float(plan.lam[0, enters].sum()) == pytest.approx(0.0, abs=1e-9)


def test_bad_inputs():
    lib = PathLibrary(3, 2)
    with pytest.raises(ValueError, match="variant must be"):
        SearchPlanner(lib, 4, 0, variant="x")
    with pytest.raises(ValueError, match="backend must be"):
        SearchPlanner(lib, 4, 0, backend="nope")
    with pytest.raises(ValueError, match="temperature .* needs a backend in"):
        SearchPlanner(lib, 4, 0, temperature=0.1)
    planner = SearchPlanner(lib, 4, 0, variant="s_mon_sharp")
    with pytest.raises(ValueError, match="A must have shape"):
        planner(torch.zeros(1, 1, 3, lib.V), torch.zeros(1, 1, 4))
    with pytest.raises(ValueError, match="plans for exactly 1"):
        planner(torch.zeros(1, 2, 4, lib.V), torch.zeros(1, 2, 4))
    with pytest.raises(ValueError, match="kappa = 0"):
        SearchPlanner(lib, 4, 0, variant="s_mon_sharp", kappa=0.1)
    with pytest.raises(ValueError, match="probability distributions"):
        NominalPlanner(lib)(torch.ones(1, 1, lib.V))
    with pytest.raises(ValueError, match="y_dim must be"):
        SearchPlanner.from_picnn(lib, tbro.PICNN(2, 3, hidden=4))
    with pytest.raises(ValueError, match="at least one"):
        stack_lifts([])


def test_picnn_set_at_its_minimum_gives_the_best_response_to_the_minimiser():
    """q just above min_m g(x, m): Ω shrinks to the minimiser m⁰, and the robust plan's value is
    the best response to m⁰ found by enumerating the library (to the set's width)."""
    import cvxpy as cp

    lib = PathLibrary(3, 4)
    net, x, _ = picnn_instance(lib, 1, 1, seed=8)
    lift = net.lift(x, torch.zeros(1, dtype=torch.float64))
    A, b = lift.A[0].detach().numpy(), lift.b[0].detach().numpy()
    V = lib.V
    y = cp.Variable(A.shape[1])
    score = A[-1] @ y - b[-1]  # the output row: g(x, m) at the lift's tightest σ
    prob = cp.Problem(cp.Minimize(score), [A[:-1] @ y <= b[:-1], y[:V] >= 0, cp.sum(y[:V]) == 1])
    prob.solve(solver=cp.CLARABEL)
    m_min = np.clip(y.value[:V], 0, None)
    q = torch.tensor([prob.value + 1e-9], dtype=torch.float64)
    A_q, b_q = lifts(net, x, q, 1, 1)
    plan = SearchPlanner.from_picnn(lib, net)(A_q.detach(), b_q.detach())
    J = lib.W @ (m_min / m_min.sum())
    assert float(plan.value[0]) == pytest.approx(J.min(), abs=1e-5)
    assert np.all(J[plan.lam[0].numpy() > 1e-6] <= J.min() + 1e-4)


def test_readme_planner_example_runs():
    import re
    from pathlib import Path

    readme = Path(__file__).resolve().parents[3] / "README.md"
    blocks = [b for b in re.findall(r"```python\n(.*?)```", readme.read_text(), flags=re.S)
              if "SearchPlanner.from_picnn" in b]
    assert len(blocks) == 1
    ns: dict = {}
    exec(compile(blocks[0], "README planner example", "exec"), ns)  # noqa: S102
    plan = ns["plan"]
    assert bool(plan.ok.all()) and plan.lam.shape == (2, 393)
    assert torch.allclose(plan.action_probs().sum(1), torch.ones(2, dtype=torch.float64))


def test_dense_backend_equals_the_qp_backend_on_the_smoothed_game():
    """The NeuRO update's planner (two targets, blocked cells, ρ = 0.1) through the batched
    dense backend: plans, values and the action distribution's gradient with respect to the
    PICNN's parameters equal the ``qp`` backend's, and nature's worst case is a distribution."""
    lib = PathLibrary(3, 4)
    n, B = 2, 4
    net, x, q = picnn_instance(lib, n, B, seed=11)
    blocked = torch.zeros(B, lib.V, dtype=torch.float64)
    blocked[:, 1] = 1.0
    weights = torch.linspace(0.0, 1.0, 4, dtype=torch.float64)
    params = [p for p in net.parameters() if p.requires_grad]
    out = {}
    for backend in ("qp", "dense"):
        planner = SearchPlanner.from_picnn(lib, net, backend=backend, temperature=0.1)
        A, b = lifts(net, x, q, B, n)
        plan = planner(A, b, blocked)
        assert bool(plan.ok.all()), planner.last_failures
        loss = (plan.action_probs() @ weights).sum() + plan.value.sum()
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        out[backend] = (plan, [g for g in grads if g is not None])
    (pq, gq), (pd, gd) = out["qp"], out["dense"]
    assert torch.allclose(pd.lam, pq.lam, atol=1e-6)
    assert torch.allclose(pd.value, pq.value, rtol=1e-8, atol=1e-8)
    assert len(gd) == len(gq) and max(float(g.abs().max()) for g in gd) > 1e-4
    for a, b_ in zip(gd, gq, strict=True):
        assert torch.allclose(a, b_, rtol=1e-4, atol=1e-7)
    assert pd.beliefs is not None
    assert torch.allclose(pd.beliefs.sum(-1), torch.ones(B, n, dtype=torch.float64), atol=1e-6)
    assert float(pd.beliefs.min()) > -1e-4, float(pd.beliefs.min())  # O(ε): certificate smoothing


def test_smoothing_leaves_nature_exact_so_the_task_gradient_reaches_the_picnn():
    """Smoothing the plan only (½ρ‖λ‖²): nature's worst cases stay distributions in their sets,
    and the gradient of the plan's value and action distribution with respect to the PICNN's
    parameters is far from zero and equals finite differences. (With every variable of the LP
    smoothed, this gradient was ~1e-11 and the beliefs summed to 1.39 on this instance.)"""
    lib = PathLibrary(3, 4)
    n, B = 2, 4
    net, x, q = picnn_instance(lib, n, B, seed=11)
    planner = SearchPlanner.from_picnn(lib, net, backend="qp", temperature=0.1)
    weights = torch.linspace(0.0, 1.0, 4, dtype=torch.float64)

    def loss():
        A, b = lifts(net, x, q, B, n)
        plan = planner(A, b)
        assert bool(plan.ok.all()), planner.last_failures
        return plan.value.sum() + (plan.action_probs() @ weights).sum(), plan, A, b

    value, plan, A, b = loss()
    beliefs = plan.beliefs.numpy()
    assert np.allclose(beliefs.sum(-1), 1.0, atol=1e-5) and beliefs.min() > -1e-4
    for j in range(B):
        for i in range(n):
            st = tbro.PICNNSet(lib.V, A.shape[2], A.shape[3] - lib.V, simplex=True)
            assert st.contains(np.clip(beliefs[j, i], 0, None), A[j, i].detach().numpy(),
                               b[j, i].detach().numpy(), tol=1e-4)
    params = [p for p in net.parameters() if p.requires_grad]
    grads = torch.autograd.grad(value, params, allow_unused=True)
    k = max((i for i, g in enumerate(grads) if g is not None),
            key=lambda i: float(grads[i].abs().max()))
    g, p = grads[k], params[k]
    assert float(g.abs().max()) > 1.0
    h = 1e-6
    for flat in (int(g.abs().argmax()), int(g.abs().argmin())):
        idx = np.unravel_index(flat, g.shape)
        with torch.no_grad():
            old = float(p[idx])
            p[idx] = old + h
            fp = float(loss()[0])
            p[idx] = old - h
            fm = float(loss()[0])
            p[idx] = old
        assert float(g[idx]) == pytest.approx((fp - fm) / (2 * h), rel=1e-4, abs=1e-5)


@pytest.mark.parametrize("n", [1, 2])
def test_dense_and_sparse_qp_paths_give_the_same_smoothed_plans_and_gradients(n):
    """NeuRO's update problem (the smoothed game, ρ = 0.1, a hidden-16 PICNN) through the qp
    backend's dense path (PIQP's dense interface and a dense LU adjoint, the default at this
    size for S-MON) and its sparse path: the same plans, values, beliefs and gradients of the
    action distribution w.r.t. the PICNN's parameters."""
    lib = PathLibrary(3, 4)
    B = 6
    net, x, q = picnn_instance(lib, n, B, seed=5, hidden=16)
    weights = torch.linspace(0.0, 1.0, 4, dtype=torch.float64)
    params = [p for p in net.parameters() if p.requires_grad]
    out = {}
    for dense in (True, False):
        planner = SearchPlanner.from_picnn(lib, net, backend="qp", temperature=0.1,
                                           solver_args={"dense": dense})
        A, b = lifts(net, x, q, B, n)
        plan = planner(A, b)
        assert bool(plan.ok.all()), planner.last_failures
        assert planner.game(n).layer.backend.last_dense is dense
        loss = (plan.action_probs() @ weights).sum() + plan.value.sum()
        grads = [g for g in torch.autograd.grad(loss, params, allow_unused=True) if g is not None]
        out[dense] = (plan, grads)
    (pd, gd), (ps, gs) = out[True], out[False]
    assert torch.allclose(pd.lam, ps.lam, atol=1e-4)
    assert torch.allclose(pd.value, ps.value, atol=1e-8)
    assert torch.allclose(pd.beliefs, ps.beliefs, atol=1e-5)
    assert len(gd) == len(gs) and max(float(g.abs().max()) for g in gd) > 1e-3
    for a, b_ in zip(gd, gs, strict=True):
        assert torch.allclose(a, b_, rtol=1e-5, atol=1e-7)
