"""PICNN: convexity in y at all times, exact polyhedral lift, input validation."""

import numpy as np
import pytest
import torch

from tbro import PICNN, PICNNSet


def _midpoint_gap(g: PICNN, n_pairs: int = 400, seed: int = 0) -> float:
    """max over random (x, y1, y2) of g(x, (y1+y2)/2) − (g(x,y1) + g(x,y2))/2 (≤ 0 iff convex)."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n_pairs, g.x_dim, generator=gen, dtype=torch.float64)
    y1 = 3 * torch.randn(n_pairs, g.y_dim, generator=gen, dtype=torch.float64)
    y2 = 3 * torch.randn(n_pairs, g.y_dim, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        return float((g(x, (y1 + y2) / 2) - (g(x, y1) + g(x, y2)) / 2).max())


@pytest.mark.parametrize("y_in_output,eps", [(True, 0.0), (False, 0.1)])
def test_convex_in_y_before_and_after_training(y_in_output, eps):
    torch.manual_seed(0)
    g = PICNN(3, 4, hidden=16, n_layers=3, y_in_output=y_in_output, eps=eps).double()
    assert _midpoint_gap(g) <= 1e-10
    # adversarial training: push W̄ towards negative values; the parametrisation keeps W̄ > 0
    opt = torch.optim.Adam(g.parameters(), lr=0.05)
    for _ in range(30):
        opt.zero_grad()
        x, y = torch.randn(64, 3, dtype=torch.float64), torch.randn(64, 4, dtype=torch.float64)
        push = sum(g.w_bar(l).sum() for l in range(1, g.n_layers + 1))  # drives W̄ towards 0
        loss = ((g(x, y) - y.sin().sum(1)) ** 2).mean() + push
        loss.backward()
        opt.step()
    assert all(bool((g.w_bar(l) >= 0).all()) for l in range(1, g.n_layers + 1))
    assert _midpoint_gap(g, seed=1) <= 1e-9


def test_nonconvex_network_fails_the_midpoint_check():
    """The check itself can fail: a PICNN with a negative W̄ is detected as non-convex."""
    torch.manual_seed(3)
    g = PICNN(2, 2, hidden=16, n_layers=2, y_in_output=False).double()
    g.w_bar = lambda l: -torch.nn.functional.softplus(g.w_raw[l - 1]) * 5  # break the guarantee
    assert _midpoint_gap(g) > 1e-6


def _projected_ascent(g: PICNN, x: torch.Tensor, q: float, c: torch.Tensor, starts: int = 64,
                      steps: int = 200) -> float:
    """max cᵀy over {g(x, y) ≤ q}: batched ascent from many starts, each step pulled back onto
    the set by bisection towards an interior point (independent of the LP lift)."""
    gen = torch.Generator().manual_seed(0)
    y0 = torch.zeros(1, g.y_dim, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([y0], lr=0.05)
    for _ in range(300):  # an interior point: approximately minimise g
        opt.zero_grad()
        g(x, y0).sum().backward()
        opt.step()
    y0 = y0.detach()
    assert float(g(x, y0).detach()) <= q
    X = x.expand(starts, -1)
    with torch.no_grad():
        y = y0 + 0.5 * torch.randn(starts, g.y_dim, generator=gen, dtype=torch.float64)
        out = g(X, y) > q
        y[out] = y0.expand(starts, -1)[out]
        for t in range(steps):
            cand = y + (0.5 / (1 + t) ** 0.5) * c
            lo = torch.zeros(starts, 1, dtype=torch.float64)
            hi = torch.ones(starts, 1, dtype=torch.float64)
            inside = (g(X, cand) <= q).unsqueeze(1)
            lo[inside] = 1.0
            for _ in range(25):  # bisection on the segment [y0, cand] for the outside ones
                mid = (lo + hi) / 2
                ok = (g(X, y0 + mid * (cand - y0)) <= q).unsqueeze(1)
                lo = torch.where(inside, lo, torch.where(ok, mid, lo))
                hi = torch.where(inside, hi, torch.where(ok, hi, mid))
            y = y0 + lo * (cand - y0)
        assert bool((g(X, y) <= q + 1e-9).all())
        return float((y @ c).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lift_is_exact(seed):
    torch.manual_seed(seed)
    g = PICNN(3, 3, hidden=8, n_layers=2, y_in_output=False, eps=0.2).double()
    x = torch.randn(1, 3, dtype=torch.float64)
    q = float(g(x, torch.zeros(1, 3, dtype=torch.float64)).detach()) + 0.5
    lift = g.lift(x, q)
    S = PICNNSet(3, lift.n_rows, lift.n_aux, compact=g.compact_sublevel_sets)
    c = torch.randn(3, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    lp_val, y_star = S.primal_max(c.numpy(), lift.A[0].detach().numpy(), lift.b[0].detach().numpy())
    # the LP's maximiser lies in the true sublevel set ...
    assert float(g(x, torch.tensor(y_star)[None])) <= q + 1e-6
    # ... and no point of the true sublevel set found independently exceeds the LP value
    asc = _projected_ascent(g, x, q, c)
    assert asc <= lp_val + 1e-6
    # the LP value is attained by that truly feasible point, so the lift is not loose either
    assert abs(float(c.numpy() @ y_star) - lp_val) <= 1e-6 * (1 + abs(lp_val))
    assert asc > -np.inf


def test_true_activations_satisfy_the_lift_with_equality_on_the_output_row():
    torch.manual_seed(0)
    g = PICNN(2, 3, hidden=5, n_layers=2, eps=0.1).double()
    x, y = torch.randn(4, 2, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64)
    s = g(x, y)
    lift = g.lift(x, s)
    # build [y; σ1; σ2; κ] from the true activations
    Ws, Vs, bs = g._layers(x)
    s1 = torch.relu(torch.einsum("boy,by->bo", Vs[0], y) + bs[0])
    s2 = torch.relu(torch.einsum("boy,by->bo", Vs[1], y) + torch.einsum("bod,bd->bo", Ws[1], s1)
                    + bs[1])
    v = torch.cat([y, s1, s2, (y - g.y_ref).abs()], 1)
    resid = torch.einsum("bmn,bn->bm", lift.A, v) - lift.b
    assert float(resid.max()) <= 1e-10
    assert torch.allclose(resid[:, -1], torch.zeros(4, dtype=torch.float64), atol=1e-10)


def test_min_score_matches_descent_and_compactness():
    torch.manual_seed(1)
    g = PICNN(2, 2, hidden=8, n_layers=2, y_in_output=False, eps=0.1).double()
    x = torch.randn(2, 2, dtype=torch.float64)
    mins = g.min_score(x)
    y = torch.zeros(2, 2, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([y], lr=0.02)
    for _ in range(2000):
        opt.zero_grad()
        g(x, y).sum().backward()
        opt.step()
    with torch.no_grad():
        found = g(x, y)
    assert bool((mins <= found + 1e-7).all())
    assert torch.allclose(mins, found, atol=1e-2)


def test_bad_input_raises_naming_the_argument():
    g = PICNN(3, 2)
    with pytest.raises(ValueError, match="x"):
        g(torch.randn(4, 5), torch.randn(4, 2))
    with pytest.raises(ValueError, match="y"):
        g(torch.randn(4, 3), torch.full((4, 2), float("nan")))
    with pytest.raises(ValueError, match="hidden"):
        PICNN(3, 2, hidden=0)
    with pytest.raises(ValueError, match="eps"):
        PICNN(3, 2, eps=-1.0)
    with pytest.raises(ValueError, match="q"):
        g.lift(torch.randn(4, 3), torch.zeros(3))
