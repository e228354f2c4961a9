"""Online conformal calibration: long-run coverage under a level shift where split conformal
fails, ACI's finite-sample bound, and no look-ahead."""

import math

import numpy as np
import pytest
import torch

from tbro import ConformalCalibrator
from tbro.online_calibration import OnlineConformal


def _shifted_stream(seed=0, n_cal=300, n_test=3000, shift=1.0):
    """|N(0,1)| scores in calibration; on test days the residual scale grows by 1 + shift."""
    rng = np.random.default_rng(seed)
    cal = np.abs(rng.normal(size=n_cal))
    test = np.abs(rng.normal(size=n_test)) * (1 + shift)
    return cal, test


@pytest.mark.parametrize("seed", [0, 1])
def test_aci_keeps_long_run_coverage_where_split_conformal_fails(seed):
    alpha = 0.1
    cal, test = _shifted_stream(seed)
    split = ConformalCalibrator(alpha)
    split.calibrate(torch.tensor(cal))
    split_cov = split.coverage(torch.tensor(test))
    assert split_cov < 0.75  # the shift breaks split conformal (target 0.9)
    aci = OnlineConformal(cal, alpha, gamma=0.01)
    _, cov = aci.thresholds(test)
    assert abs((1 - cov.mean()) - alpha) <= aci.aci_bound()  # the theorem's bound
    assert abs(cov.mean() - (1 - alpha)) < 0.02  # and in fact close
    rolling = OnlineConformal(cal, alpha, gamma=0.0, window=200)
    _, cov_r = rolling.thresholds(test)
    assert abs(cov_r.mean() - (1 - alpha)) < 0.03


def test_thresholds_use_only_past_scores():
    cal = np.arange(1.0, 20.0)
    a = OnlineConformal(cal, 0.1, gamma=0.05, window=10)
    b = OnlineConformal(cal, 0.1, gamma=0.05, window=10)
    stream = np.array([5.0, 50.0, 0.5, 7.0, 100.0])
    qa, _ = a.thresholds(stream)
    qb, _ = b.thresholds(np.r_[stream[:3], 1e6, 1e6])  # change the future only
    assert np.array_equal(qa[:4], qb[:4])  # q_t depends on days < t


def test_exchangeable_stream_without_updates_is_split_conformal():
    rng = np.random.default_rng(3)
    cal = np.abs(rng.normal(size=199))
    oc = OnlineConformal(cal, 0.1, gamma=0.0)
    split = ConformalCalibrator(0.1)
    assert oc.quantile() == pytest.approx(split.calibrate(torch.tensor(cal)))


def test_extreme_levels_and_bad_arguments():
    oc = OnlineConformal([1.0, 2.0, 3.0], 0.5, gamma=1.0)
    oc.update(10.0)  # miss: alpha_t = 0.5 + 1 * (0.5 - 1) = 0
    assert oc.quantile() == math.inf and oc.quantile(clip=True) == 10.0
    with pytest.raises(ValueError, match="gamma"):
        OnlineConformal([1.0], 0.1, gamma=-1)
    with pytest.raises(ValueError, match="window"):
        OnlineConformal([1.0], 0.1, window=0)
    with pytest.raises(ValueError, match="cal_scores"):
        OnlineConformal([], 0.1)
    with pytest.raises(ValueError, match="score"):
        OnlineConformal([1.0], 0.1).update(float("nan"))
