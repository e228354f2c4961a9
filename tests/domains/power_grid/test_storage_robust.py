"""Robust storage layers: the robust value equals the worst case found by solving the inner max
directly, for box, ellipsoid and PICNN sets, and the standardised-to-price map is exact."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import torch

import tbro
from domains.power_grid.storage.problem import box_robust_problem, realised_cost_np
from domains.power_grid.storage.robust import StorageLayers, check_set_kind, to_price_units

T = 24
H = np.arange(T)
PRICE = 30 + 25 * np.exp(-((H - 17) ** 2) / 8.0) - 8 * np.exp(-((H - 4) ** 2) / 6.0)
MU = torch.tensor(PRICE, dtype=torch.float64)
SD = torch.tensor(8.0 + H / 3.0, dtype=torch.float64)


def _inner_max(set_kind: str, d: np.ndarray, params: list[np.ndarray], lower: float,
               upper: float) -> float:
    """max_{y in set} yᵀd solved as a plain cvxpy problem (primal side, no support function)."""
    y = cp.Variable(T)
    if set_kind == "box":
        c, r = params
        cons = [y >= c - r, y <= c + r]
    elif set_kind == "ellipsoid":
        m, L = params
        w = cp.Variable(T)
        cons = [y == m + L @ w, cp.norm(w, 2) <= 1]
    else:
        A, b = params
        s = cp.Variable(A.shape[1] - T)
        cons = [A[:, :T] @ y + A[:, T:] @ s <= b, y >= lower, y <= upper]
    prob = cp.Problem(cp.Maximize(d @ y), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(prob.value)


def _std_params(set_kind: str, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    """Batched (B=2) set parameters in standardised units."""
    if set_kind == "box":
        c = torch.tensor(rng.normal(0, 0.3, (2, T)))
        return c, torch.tensor(rng.uniform(0.2, 1.0, (2, T)))
    if set_kind == "ellipsoid":
        L = torch.tensor(np.tril(rng.normal(0, 0.2, (2, T, T))) + 0.5 * np.eye(T))
        return torch.tensor(rng.normal(0, 0.3, (2, T))), L
    torch.manual_seed(0)
    net = tbro.PICNN(3, T, hidden=8, n_layers=2, eps=0.05).double()
    x = torch.tensor(rng.normal(size=(2, 3)))
    y0 = torch.zeros(2, T, dtype=torch.float64)
    q = net(x, y0) + 1.0  # the centre is strictly inside: non-empty set
    lift = net.lift(x, q.detach())
    return lift.A.detach(), lift.b.detach()


@pytest.mark.parametrize("set_kind", ["box", "ellipsoid", "picnn"])
def test_robust_value_equals_direct_inner_max(set_kind: str) -> None:
    rng = np.random.default_rng(7)
    layers = StorageLayers(price_lower=0.0, price_upper=300.0)
    pp = to_price_units(set_kind, _std_params(set_kind, rng), MU, SD)
    res = layers.solve(set_kind, pp)
    assert bool(res.ok.all())
    zi, zo, zs = (t.detach().numpy() for t in res.solution)
    for i in range(2):
        reg = realised_cost_np(np.zeros(T), zi[i], zo[i], zs[i])
        worst = _inner_max(set_kind, zi[i] - zo[i], [p[i].numpy() for p in pp], 0.0, 300.0)
        assert float(res.value[i]) == pytest.approx(reg + worst, rel=1e-4, abs=1e-4)
        # The robust decision trades; otherwise the check would be vacuous.
        assert np.abs(zi[i] - zo[i]).max() > 1e-3


def test_tbro_box_counterpart_matches_hand_written() -> None:
    layers = StorageLayers()
    c = torch.tensor(PRICE)
    r = torch.tensor(0.3 * PRICE)
    res = layers.solve("box", (c, r))
    hand = box_robust_problem()
    hand.parameters[0].value, hand.parameters[1].value = PRICE, 0.3 * PRICE
    hand.problem.solve(solver=cp.CLARABEL)
    assert float(res.value) == pytest.approx(hand.problem.value, rel=1e-5, abs=1e-5)


def test_price_map_preserves_membership() -> None:
    rng = np.random.default_rng(3)
    mu, sd = MU.numpy(), SD.numpy()
    # Box: ỹ on a corner maps to the corner of the mapped box.
    c, r = _std_params("box", rng)
    pc, pr = to_price_units("box", (c, r), MU, SD)
    corner = (c + r)[0].numpy()
    np.testing.assert_allclose(mu + sd * corner, (pc + pr)[0].numpy())
    # Ellipsoid: ỹ = m̃ + L̃w maps to m + Lw with the same w.
    m, L = _std_params("ellipsoid", rng)
    pm, pL = to_price_units("ellipsoid", (m, L), MU, SD)
    w = rng.normal(size=T)
    np.testing.assert_allclose(mu + sd * (m[0].numpy() + L[0].numpy() @ w),
                               pm[0].numpy() + pL[0].numpy() @ w, rtol=1e-12)
    # PICNN: A[ỹ; σ] - b equals A'[μ + sỹ; σ] - b' for any (ỹ, σ).
    A, b = _std_params("picnn", rng)
    pA, pb = to_price_units("picnn", (A, b), MU, SD)
    yt = rng.normal(size=T)
    sig = rng.normal(size=A.shape[-1] - T)
    lhs = A[0].numpy() @ np.r_[yt, sig] - b[0].numpy()
    rhs = pA[0].numpy() @ np.r_[mu + sd * yt, sig] - pb[0].numpy()
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)


def test_bound_hits_and_bad_kind() -> None:
    with pytest.raises(ValueError, match="set_kind"):
        check_set_kind("sphere")
    with pytest.raises(ValueError, match="price_lower"):
        StorageLayers(price_lower=5.0, price_upper=1.0)
    rng = np.random.default_rng(7)
    A, b = _std_params("picnn", rng)
    # A huge q makes the sublevel set reach far below $45: with price_lower = 45 the worst case
    # of every discharge hour sits on the bound, the battery still sells, and the guard is hit.
    big = (A, b + 1e4 * (torch.arange(b.shape[-1]) == b.shape[-1] - 1))
    guarded = StorageLayers(price_lower=45.0, price_upper=300.0)
    pp = to_price_units("picnn", big, MU, SD)
    res = guarded.solve("picnn", pp)
    assert float(res.solution[1].sum()) > 0.1
    assert guarded.bound_hits("picnn", pp, res.solution[0], res.solution[1]).all()
    # The moderate set of the other tests lies inside [0, 300]: no hit.
    layers = StorageLayers(price_lower=0.0, price_upper=300.0)
    pp = to_price_units("picnn", (A, b), MU, SD)
    res = layers.solve("picnn", pp)
    assert not layers.bound_hits("picnn", pp, res.solution[0], res.solution[1]).any()
    assert not layers.bound_hits("box", pp, res.solution[0], res.solution[1]).any()
