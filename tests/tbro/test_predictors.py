"""Set predictors: calibrated parameters describe exactly {y : score ≤ q}; the PICNN guard."""

import numpy as np
import pytest
import torch
from torch import nn

from tbro import AdditiveBoxPredictor, BoxPredictor, ConformalCalibrator, EllipsoidPredictor, PICNNPredictor


def _x(n=6, d=3, seed=0):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


@pytest.mark.parametrize("cls", [BoxPredictor, AdditiveBoxPredictor, EllipsoidPredictor,
                                 PICNNPredictor])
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
