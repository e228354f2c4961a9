"""Split conformal: the rank rule, the coverage guarantee (statistically), validation."""

import math
import warnings

import numpy as np
import pytest
import torch

from tbro import ConformalCalibrator, box_score, conformal_quantile, conformal_rank, ellipsoid_score


def test_rank_rule_matches_formula():
    assert conformal_rank(99, 0.1) == 90      # (100)(0.9) = 90 exactly, no float creep to 91
    assert conformal_rank(10, 0.1) == 10      # ceil(9.9)
    assert conformal_rank(9, 0.1) == 9
    assert conformal_rank(8, 0.1) == 9        # > n: the set is everything
    scores = torch.arange(1.0, 11.0)
    assert float(conformal_quantile(scores, 0.2)) == 9.0  # ceil(11 * 0.8) = 9 → 9th smallest


def test_too_few_scores_gives_infinite_q_with_warning():
    with pytest.warns(RuntimeWarning, match="too small"):
        q = conformal_quantile(torch.randn(5), 0.1)
    assert math.isinf(float(q))


@pytest.mark.parametrize("alpha,n", [(0.1, 50), (0.2, 20), (0.05, 200), (0.3, 9)])
def test_coverage_within_guarantee(alpha, n):
    """Over 2000 calibration/test draws, mean coverage ∈ [1−α, 1−α+1/(n+1)] up to 3 s.e."""
    rng = np.random.default_rng(int(alpha * 1000) + n)
    draws, m = 2000, 200
    covs = np.empty(draws)
    cal = ConformalCalibrator(alpha)
    for i in range(draws):
        s = torch.from_numpy(rng.standard_t(3, size=n + m))  # heavy tails, continuous
        cal.calibrate(s[:n])
        covs[i] = cal.coverage(s[n:])
    lo, hi = cal.bounds
    se = covs.std(ddof=1) / np.sqrt(draws)
    assert lo - 3 * se <= covs.mean() <= hi + 3 * se
    # the guarantee is not vacuous: exact expected coverage is k/(n+1)
    assert abs(covs.mean() - conformal_rank(n, alpha) / (n + 1)) <= 4 * se


def test_gradient_of_quantile_is_the_selected_score():
    s = torch.tensor([0.3, 2.0, 1.0, 0.1, 5.0], requires_grad=True)
    q = conformal_quantile(s, 0.4)  # k = ceil(6*0.6) = 4 → value 2.0
    q.backward()
    assert float(q) == 2.0
    assert s.grad.tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_alpha_outside_unit_interval_rejected(bad):
    with pytest.raises(ValueError, match="alpha"):
        ConformalCalibrator(bad)
    with pytest.raises(ValueError, match="alpha"):
        conformal_quantile(torch.randn(10), bad)


def test_confidence_level_alias_and_errors():
    assert ConformalCalibrator(confidence_level=0.9).alpha == pytest.approx(0.1)
    with pytest.raises(ValueError, match="confidence_level"):
        ConformalCalibrator(confidence_level=1.2)
    with pytest.raises(ValueError, match="exactly one"):
        ConformalCalibrator(0.1, confidence_level=0.9)
    c = ConformalCalibrator(0.1)
    with pytest.raises(ValueError, match="empty"):
        c.calibrate(torch.tensor([]))
    with pytest.raises(ValueError, match="NaN"):
        c.calibrate(torch.tensor([1.0, float("nan")]))
    with pytest.raises(RuntimeError, match="calibrate"):
        c.coverage(torch.randn(3))


def test_box_and_ellipsoid_scores_define_their_sets():
    torch.manual_seed(0)
    c, r = torch.randn(4), torch.rand(4) + 0.1
    y = torch.randn(100, 4)
    s = box_score(y, c, r)
    inside = ((y - c).abs() <= 1.3 * r).all(1)
    assert torch.equal(s <= 1.3, inside)
    L = torch.tril(torch.randn(4, 4)) + 3 * torch.eye(4)
    mu = torch.randn(4)
    e = ellipsoid_score(y, mu, L)
    w = torch.linalg.solve(L, (y - mu).T).T
    assert torch.allclose(e, w.norm(dim=1), atol=1e-5)
    with pytest.raises(ValueError, match="radius"):
        box_score(y, c, -r)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ConformalCalibrator(0.1).calibrate(torch.randn(20))
