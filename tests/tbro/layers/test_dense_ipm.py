"""The batched dense interior-point QP solver: optimal on random LPs and QPs (= Clarabel through
cvxpy), infeasible members reported without disturbing the others, the equality-only path."""

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro.layers.dense_ipm import scaled_residuals, solve_qp_batch


def _batch(B=6, n=10, me=3, mi=16, seed=0):
    """Random feasible bounded QPs (every other one an LP) and their cvxpy solutions."""
    rng = np.random.default_rng(seed)
    data, ref = [], []
    for i in range(B):
        M = rng.normal(size=(n, n))
        P = M @ M.T * (i % 2)
        q = rng.normal(size=n)
        E = rng.normal(size=(me, n))
        x0 = rng.normal(size=n)
        G = np.vstack([rng.normal(size=(mi, n)), np.eye(n), -np.eye(n)])
        h = np.concatenate([G[:mi] @ x0 + rng.uniform(0.1, 1.0, mi), 5.0 * np.ones(2 * n)])
        x = cp.Variable(n)
        prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(P)) + q @ x),
                          [E @ x == E @ x0, G @ x <= h])
        prob.solve(solver=cp.CLARABEL)
        data.append((P, q, E, E @ x0, G, h))
        ref.append((x.value, prob.value))
    cols = [torch.tensor(np.array(c)) for c in zip(*data, strict=True)]
    return cols, ref


def test_random_lps_and_qps_are_solved_to_optimality():
    (P, q, E, e, G, h), ref = _batch()
    r = solve_qp_batch(P, q, E, e, G, h)
    assert bool(r.converged.all()) and int(r.iterations.max()) < 40
    pr, du, gap = scaled_residuals(P, q, E, e, G, h, r.x, r.y, r.z, r.s)
    assert float(torch.stack([pr, du, gap]).max()) < 1e-9
    assert bool((r.s >= 0).all() and (r.z >= 0).all())
    for i, (x_ref, v_ref) in enumerate(ref):
        x = r.x[i]
        v = float(0.5 * x @ P[i] @ x + q[i] @ x)
        assert v == pytest.approx(v_ref, rel=1e-6, abs=1e-7)
        assert v <= v_ref + 1e-7  # at least as good as Clarabel at its default tolerance
        assert np.allclose(x.numpy(), x_ref, atol=1e-4)


def test_an_infeasible_member_is_reported_and_the_others_are_unchanged():
    (P, q, E, e, G, h), _ = _batch(B=4)
    good = solve_qp_batch(P, q, E, e, G, h)
    # member 0: add e_0 ≤ E_0 x − 1 and −E_0 x ≤ −e_0 − 1, contradicting E_0 x = e_0
    extra_G = torch.zeros(4, 2, G.shape[2], dtype=G.dtype)
    extra_h = torch.ones(4, 2, dtype=G.dtype)
    extra_G[0, 0], extra_G[0, 1] = E[0, 0], -E[0, 0]
    extra_h[0, 0], extra_h[0, 1] = e[0, 0] - 1.0, -e[0, 0] - 1.0
    r = solve_qp_batch(P, q, E, e, torch.cat([G, extra_G], 1), torch.cat([h, extra_h], 1))
    assert r.converged.tolist() == [False, True, True, True]
    assert torch.allclose(r.x[1:], good.x[1:], atol=1e-7)


def test_equality_only_problems_take_one_solve():
    rng = np.random.default_rng(2)
    n, me = 5, 2
    M = rng.normal(size=(n, n))
    P = torch.tensor(M @ M.T + np.eye(n))[None]
    q, E, e = (torch.tensor(rng.normal(size=s))[None] for s in ((n,), (me, n), (me,)))
    r = solve_qp_batch(P, q, E, e, torch.zeros(1, 0, n, dtype=P.dtype),
                       torch.zeros(1, 0, dtype=P.dtype))
    kkt = torch.cat([torch.cat([P[0], E[0].T], 1), torch.cat([E[0], torch.zeros(me, me,
                                                                                 dtype=P.dtype)], 1)])
    sol = torch.linalg.solve(kkt, torch.cat([-q[0], e[0]]))
    assert bool(r.converged[0]) and torch.allclose(r.x[0], sol[:n], atol=1e-10)


def test_bad_settings_raise():
    (P, q, E, e, G, h), _ = _batch(B=1)
    with pytest.raises(ValueError, match="tol"):
        solve_qp_batch(P, q, E, e, G, h, tol=0.0)
