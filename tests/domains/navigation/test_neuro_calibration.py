"""NeuRO's rollout calibrator: q comes from past pairs only, and on a fixed synthetic stream of
features its empirical coverage of the next (held-out) pairs is within a few points of 1 − α."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import tbro
from tbro_domains.navigation.agents.rollout_calibration import RolloutCalibrator

torch.set_num_threads(1)
X_DIM, V = 4, 10


def stream(seed: int, batches: int, size: int, net: tbro.PICNN) -> list[tuple]:
    """Fixed synthetic (x, true cell) batches: x ~ N(0, I), the cell drawn from the softmax of a
    different score (so the PICNN is misspecified, as a model in training is)."""
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(X_DIM, V, generator=gen)
    out = []
    for _ in range(batches):
        x = torch.randn(size, X_DIM, generator=gen)
        cells = torch.multinomial(torch.softmax(2 * x @ w, -1), 1, generator=gen).squeeze(1)
        out.append((x, cells))
    return out


def score_fn(net: tbro.PICNN):
    eye = torch.eye(V)
    return lambda x, c: net(x, eye[c])


@pytest.fixture(scope="module")
def net() -> tbro.PICNN:
    torch.manual_seed(0)
    return tbro.PICNN(X_DIM, V, hidden=8)


@pytest.mark.parametrize("alpha", [0.1, 0.2])
def test_coverage_on_held_out_batches_is_near_the_target(net, alpha):
    cal = RolloutCalibrator(alpha, X_DIM, capacity=1000)
    score = score_fn(net)
    covered = []
    for t, (x, cells) in enumerate(stream(1, 40, 100, net)):
        if t >= 5:  # enough past pairs: q is finite
            assert math.isfinite(cal.q)
            covered.append(cal.coverage(score(x, cells)))
        cal.add(x, cells)
        cal.recalibrate(score)
    mean = float(np.mean(covered))
    lo, hi = tbro.coverage_bounds(1000, alpha)
    assert lo - 0.03 <= mean <= hi + 0.03, mean
    # and the per-batch coverage really varies (the check is not vacuous)
    assert np.std(covered) > 0.005


def test_q_uses_only_past_pairs(net):
    score = score_fn(net)
    a = stream(2, 12, 50, net)
    b = a[:6] + stream(3, 6, 50, net)  # the same past, a different future
    qs = []
    for data in (a, b):
        cal = RolloutCalibrator(0.1, X_DIM, capacity=200)
        q_seq = []
        for x, cells in data:
            q_seq.append(cal.q)  # the threshold the batch is decided with
            cal.add(x, cells)
            assert cal.q == q_seq[-1]  # adding pairs does not move q before recalibrate()
            cal.recalibrate(score)
        qs.append(q_seq)
    assert qs[0][:7] == qs[1][:7]  # q_t depends on batches < t only
    assert qs[0][7:] != qs[1][7:]  # ... and does depend on them
    # the threshold is the conformal quantile of the buffer's most recent `capacity` scores
    cal = RolloutCalibrator(0.1, X_DIM, capacity=200)
    for x, cells in a:
        cal.add(x, cells)
    q = cal.recalibrate(score)
    xs = torch.cat([x for x, _ in a])[-200:]
    cs = torch.cat([c for _, c in a])[-200:]
    with torch.no_grad():
        ref = float(tbro.conformal_quantile(score(xs, cs).double(), 0.1))
    assert q == ref and cal.n_calibrated == 200 and len(cal) == 200


def test_too_few_pairs_give_the_whole_simplex_and_state_round_trips(net):
    cal = RolloutCalibrator(0.1, X_DIM)
    assert cal.recalibrate(score_fn(net)) == math.inf
    x, cells = stream(4, 1, 8, net)[0]  # 8 < ⌈1/α⌉ − 1 = 9
    cal.add(x, cells)
    assert cal.recalibrate(score_fn(net)) == math.inf and cal.coverage(torch.zeros(3)) == 1.0
    cal.add(*stream(5, 1, 8, net)[0])
    q = cal.recalibrate(score_fn(net))
    assert math.isfinite(q)
    other = RolloutCalibrator(0.1, X_DIM)
    other.load_state_dict(cal.state_dict())
    assert other.q == q and torch.equal(other.x, cal.x) and torch.equal(other.cells, cal.cells)
    with pytest.raises(ValueError, match="alpha"):
        RolloutCalibrator(0.2, X_DIM).load_state_dict(cal.state_dict())
    with pytest.raises(ValueError, match="x must have shape"):
        cal.add(torch.zeros(2, X_DIM + 1), torch.zeros(2, dtype=torch.long))
    with pytest.raises(ValueError, match="alpha"):
        RolloutCalibrator(1.5, X_DIM)
