"""RobustTask: the core's wiring of nominal problem + predicted set -> cached robust layer."""

import cvxpy as cp
import numpy as np
import pytest
import torch

import tbro

N = 3


def _nominal(bounds=None):
    z, t, d = cp.Variable(N, nonneg=True), cp.Variable(N), cp.Parameter(N, name="demand")
    b, h, c = np.array([4.0, 5.0, 3.0]), np.full(N, 0.5), np.array([1.0, 1.5, 0.8])
    prob = cp.Problem(cp.Minimize(c @ z + cp.sum(t) + 0.01 * cp.sum_squares(z)),
                      [t >= cp.multiply(b, d - z), t >= cp.multiply(h, z - d)])
    return tbro.NominalProblem(prob, uncertain=d, variables=[z], bounds=bounds)


def _task(target_map=None, bounds=None):
    return tbro.RobustTask(lambda: _nominal(bounds), lambda y, r, x: (r.solution[0] - y).abs().sum(-1),
                           target_map=target_map)


def test_one_layer_per_set_structure():
    task = _task()
    assert task.layer(tbro.BoxSet(N)) is task.layer(tbro.BoxSet(N))
    assert task.layer(tbro.BoxSet(N)) is not task.layer(tbro.EllipsoidSet(N))
    a = tbro.PICNNSet(N, 5, 2, compact=True)
    b = tbro.PICNNSet(N, 7, 2, compact=True)
    assert task.layer(a) is not task.layer(b)
    with pytest.raises(ValueError, match="dimension"):
        task.layer(tbro.BoxSet(N + 1))


def test_nominal_decision_is_the_robust_decision_at_a_zero_width_box():
    task = _task()
    y = torch.tensor([[2.0, 3.0, 2.5], [4.0, 1.0, 3.0]], dtype=torch.float64)
    point = task.decide_point(y)
    box = task.decide(tbro.BoxSet(N), (y, torch.zeros_like(y)))
    assert bool(point.ok.all()) and bool(box.ok.all())
    assert torch.allclose(point.solution[0], box.solution[0], atol=1e-6)
    assert torch.allclose(point.value, box.value, atol=1e-6)
    # a wider box orders more (backorder is dearer than holding): robustness changes the decision
    wide = task.decide(tbro.BoxSet(N), (y, torch.ones_like(y)))
    assert bool((wide.solution[0] > point.solution[0] + 1e-3).all())


def test_target_map_maps_sets_and_points_exactly():
    m = tbro.AffineMap(torch.tensor([10.0, 20.0, 30.0]), torch.tensor([2.0, 3.0, 4.0]))
    mapped, plain = _task(target_map=m), _task()
    u = torch.tensor([[0.5, -1.0, 0.2]], dtype=torch.float64)
    r = torch.tensor([[0.3, 0.1, 0.2]], dtype=torch.float64)
    a = mapped.decide(tbro.BoxSet(N), (u, r))
    b = plain.decide(tbro.BoxSet(N), (m(u), m.scale * r))
    assert torch.allclose(a.solution[0], b.solution[0], atol=1e-7)
    assert torch.allclose(mapped.decide_point(u).solution[0], plain.decide_point(m(u)).solution[0],
                          atol=1e-7)


def test_declared_bounds_reach_picnn_sets_only():
    task = _task(bounds=(0.0, 9.0))
    p = task.problem_set(tbro.PICNNSet(N, 5, 2, compact=True))
    assert np.allclose(p.lower, 0.0) and np.allclose(p.upper, 9.0)
    assert task.problem_set(tbro.BoxSet(N)).signature() == ("BoxSet", N)


def test_set_params_are_checked():
    task = _task()
    with pytest.raises(ValueError, match="set_params"):
        task.decide(tbro.BoxSet(N), (torch.zeros(N),))
    with pytest.raises(ValueError, match="box_radius must be non-negative"):
        task.decide(tbro.BoxSet(N), (torch.zeros(N), -torch.ones(N)))
    with pytest.raises(ValueError, match="shape"):
        task.decide(tbro.BoxSet(N), (torch.zeros(N + 1), torch.ones(N + 1)))
    with pytest.raises(ValueError, match="y contains NaN"):
        task.decide_point(torch.full((1, N), float("nan")))
    with pytest.raises(ValueError, match="uncertain"):
        tbro.NominalProblem(_nominal().problem, uncertain=cp.Parameter(N), variables=[])
