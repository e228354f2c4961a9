"""Set predictors: calibrated parameters describe exactly {y : score ≤ q}; the PICNN guard."""

import numpy as np
import pytest
import torch
from torch import nn

from tbro import (
    AdditiveBoxPredictor,
    BoxPredictor,
    ConformalCalibrator,
    EllipsoidPredictor,
    PICNNPredictor,
    QuantileBandPredictor,
    pinball_loss,
)


def _x(n=6, d=3, seed=0):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


@pytest.mark.parametrize("cls", [BoxPredictor, AdditiveBoxPredictor, EllipsoidPredictor,
                                 PICNNPredictor, QuantileBandPredictor])
def test_membership_agrees_with_score(cls):
    torch.manual_seed(0)
    model = cls(nn.Identity(), 3, 2).double()
    x = _x()
    y = torch.randn(6, 2, dtype=torch.float64)
    with torch.no_grad():
        s = model.score(x, y)
        q = float(s.median())
        params = model.set_params(x, q)
    S = model.make_set()
    for i in range(6):
        inside = S.contains(y[i].numpy(), *[p[i].numpy() for p in params], tol=1e-7)
        if abs(float(s[i]) - q) > 1e-6:
            assert inside == bool(s[i] <= q), (i, float(s[i]), q)


def test_picnn_guard_fires_when_q_is_below_the_minimum_and_is_reported():
    torch.manual_seed(1)
    model = PICNNPredictor(nn.Identity(), 3, 2).double()
    x = _x(4)
    with torch.no_grad():
        mins = model.picnn.min_score(model.features(x))
        q = float(mins.min()) - 1.0            # every set would be empty
        with pytest.warns(RuntimeWarning, match="guard fired for 4 of 4"):
            A, b = model.set_params(x, q)
    assert model.guard_fired == 4
    S = model.make_set()
    for i in range(4):                         # non-empty now: the set's LP has a maximiser
        val, u = S.primal_max(np.ones(2), A[i].numpy(), b[i].numpy())
        assert np.isfinite(val)


def test_predictors_reject_bad_input():
    model = BoxPredictor(nn.Identity(), 3, 2)
    with pytest.raises(ValueError, match="x contains NaN"):
        model.score(torch.full((2, 3), float("nan")), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="feat_dim"):
        BoxPredictor(nn.Identity(), 4, 2).score(torch.zeros(2, 3), torch.zeros(2, 2))


def test_additive_box_coverage_is_within_the_conformal_bounds_on_exchangeable_data():
    """Over 300 exchangeable draws of (calibration, test) data, mean test coverage of the additive
    box lies in [1 − α, 1 − α + 1/(n+1)] up to Monte-Carlo error (any fixed score function)."""
    torch.manual_seed(0)
    model = AdditiveBoxPredictor(nn.Identity(), 3, 2).double()
    rng = np.random.default_rng(0)
    alpha, n = 0.1, 49
    covs = []
    with torch.no_grad():
        for _ in range(300):
            x = torch.tensor(rng.normal(size=(n + 200, 3)))
            y = x[:, :2] * 0.5 + torch.tensor(rng.standard_t(4, size=(n + 200, 2))) * (1 + x[:, 2:].abs())
            cal = ConformalCalibrator(alpha)
            cal.calibrate(model.score(x[:n], y[:n]))
            covs.append(cal.coverage(model.score(x[n:], y[n:])))
    lo, hi = cal.bounds
    m, se = float(np.mean(covs)), float(np.std(covs) / np.sqrt(len(covs)))
    assert lo - 3 * se <= m <= hi + 3 * se, (m, lo, hi, se)
    # the calibrated box contains exactly the points with score <= q (radius r + q, clipped at 0)
    c, r = model.set_params(x[:5], cal.q)
    inside = ((y[:5] - c).abs() <= r + 1e-12).all(-1)
    assert torch.equal(inside, model.score(x[:5], y[:5]) <= cal.q)


def test_picnn_eps_ratio_grows_with_eps():
    x = _x(40)
    y = torch.randn(40, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    ratios = []
    for eps in (0.01, 1.0):
        torch.manual_seed(0)
        model = PICNNPredictor(nn.Identity(), 3, 2, eps=eps).double()
        ratios.append(model.eps_ratio(x, y))
    assert 0 < ratios[0] < ratios[1]
    assert ratios[1] == pytest.approx(100 * ratios[0], rel=1e-6)  # same weights, ε scaled 100x


def test_quantile_band_coverage_is_within_the_conformal_bounds_at_every_level():
    """CQR: over 200 exchangeable draws, mean test coverage at each level α lies in
    [1 − α, 1 − α + 1/(n+1)] up to Monte-Carlo error; the box is exactly [lo − q, hi + q]."""
    torch.manual_seed(0)
    alphas = (0.05, 0.2)
    model = QuantileBandPredictor(nn.Identity(), 3, 2, alphas=alphas).double()
    rng = np.random.default_rng(1)
    n = 49
    for alpha in alphas:
        at = model.at_level(alpha)
        covs = []
        with torch.no_grad():
            for _ in range(200):
                x = torch.tensor(rng.normal(size=(n + 200, 3)))
                y = x[:, :2] + torch.tensor(rng.standard_t(4, size=(n + 200, 2))) * (
                    1 + x[:, 2:].abs())
                cal = ConformalCalibrator(alpha)
                cal.calibrate(at.score(x[:n], y[:n]))
                covs.append(cal.coverage(at.score(x[n:], y[n:])))
        lo, hi = cal.bounds
        m, se = float(np.mean(covs)), float(np.std(covs) / np.sqrt(len(covs)))
        assert lo - 3 * se <= m <= hi + 3 * se, (alpha, m, lo, hi, se)
        with torch.no_grad():
            c, r = at.set_params(x[:6], cal.q)
            band_lo, band_hi = at.heads(x[:6])
        assert torch.allclose(c - r, torch.minimum(band_lo - cal.q, c), atol=1e-12)
        inside = ((y[:6] - c).abs() <= r + 1e-12).all(-1)
        assert torch.equal(inside, at.score(x[:6], y[:6]) <= cal.q)


def test_quantile_band_learns_the_quantiles_by_pinball_loss():
    """Trained on y = x₀ + (0.5 + |x₁|)·N(0,1), each band covers about 1 − α of fresh data before
    any calibration, and the bands are nested (a smaller α gives a wider band)."""
    torch.manual_seed(0)
    alphas = (0.05, 0.2)
    backbone = nn.Sequential(nn.Linear(2, 32), nn.ReLU(), nn.Linear(32, 32), nn.ReLU())
    model = QuantileBandPredictor(backbone, 32, 1, alphas=alphas).double()
    g = torch.Generator().manual_seed(0)

    def draw(k):
        x = torch.randn(k, 2, generator=g, dtype=torch.float64)
        return x, x[:, :1] + (0.5 + x[:, 1:].abs()) * torch.randn(k, 1, generator=g,
                                                                  dtype=torch.float64)

    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(600):
        x, y = draw(256)
        opt.zero_grad()
        model.pred_loss(x, y).backward()
        opt.step()
    x, y = draw(4000)
    with torch.no_grad():
        widths = []
        for alpha in alphas:
            lo, hi = model.at_level(alpha).heads(x)
            cover = float(((y >= lo) & (y <= hi)).double().mean())
            assert abs(cover - (1 - alpha)) < 0.04, (alpha, cover)
            widths.append(float((hi - lo).mean()))
    assert widths[0] > widths[1]


def test_quantile_band_levels_share_parameters_and_refuse_unknown_levels():
    model = QuantileBandPredictor(nn.Identity(), 3, 2, alphas=(0.1, 0.2)).double()
    view = model.at_level(0.2)
    assert view is not model and view.level == 0.2 and model.level == 0.1
    assert {id(p) for p in view.parameters()} == {id(p) for p in model.parameters()}
    assert model.at_level(0.1) is model
    with pytest.raises(ValueError, match="alpha=0.05 is not one of"):
        model.at_level(0.05)
    with pytest.raises(ValueError, match="alphas must be levels"):
        QuantileBandPredictor(nn.Identity(), 3, 2, alphas=(0.0,))
    # the pinball loss is minimised by the τ-quantile
    y = torch.arange(101, dtype=torch.float64)
    losses = [float(pinball_loss(y, torch.tensor(v, dtype=torch.float64), 0.9))
              for v in (80.0, 90.0, 100.0)]
    assert losses[1] < losses[0] and losses[1] < losses[2]
