"""The core's soundness guards: compact PICNN sets, a non-emptiness guard that respects the
bounds, input checks that name the argument, and box-set membership with a bad radius."""

import warnings

import cvxpy as cp
import numpy as np
import pytest
import torch

from tbro import PICNN, BoxSet, PICNNPredictor, PICNNSet


def _unbounded_direction(net, x, q):
    """Max of ‖y‖∞ over the lifted sublevel set (no bounds): inf if the LP is unbounded."""
    lift = net.lift(x, q)
    A, b = lift.A[0].detach().numpy(), lift.b[0].detach().numpy()
    v = cp.Variable(A.shape[1])
    d = np.random.default_rng(0).normal(size=net.y_dim)
    prob = cp.Problem(cp.Maximize(d @ v[: net.y_dim]), [A @ v <= b])
    prob.solve(solver=cp.CLARABEL)
    return prob.status


def test_y_in_output_can_make_sets_unbounded_and_is_refused_without_bounds():
    unbounded = 0
    for seed in range(10):
        torch.manual_seed(seed)
        net = PICNN(3, 4, hidden=8, y_in_output=True, eps=0.05).double()
        x = torch.randn(1, 3, dtype=torch.float64)
        q = net(x, torch.zeros(1, 4, dtype=torch.float64)).detach() + 1.0
        unbounded += _unbounded_direction(net, x, q) in ("unbounded", "unbounded_inaccurate")
        assert not net.compact_sublevel_sets
    assert unbounded >= 5  # the claim that eps bounds the set is false with y_in_output=True
    torch.manual_seed(0)
    compact = PICNN(3, 4, hidden=8, y_in_output=False, eps=0.05).double()
    x = torch.randn(1, 3, dtype=torch.float64)
    q = compact(x, torch.zeros(1, 4, dtype=torch.float64)).detach() + 1.0
    assert compact.compact_sublevel_sets and _unbounded_direction(compact, x, q) == "optimal"
    with pytest.raises(ValueError, match="can be unbounded"):
        PICNNSet(4, 10, 3)
    with pytest.raises(ValueError, match="can be unbounded"):
        PICNNSet(4, 10, 3, lower=0.0)
    PICNNSet(4, 10, 3, lower=0.0, upper=1.0)
    PICNNSet(4, 10, 3, compact=True)
    with pytest.raises(ValueError, match="unbounded"):
        PICNNPredictor(torch.nn.Identity(), 3, 4, y_in_output=True)
    with pytest.raises(ValueError, match="unbounded"):
        PICNNPredictor(torch.nn.Identity(), 3, 4, eps=0.0)
    assert PICNNPredictor(torch.nn.Identity(), 3, 4).make_set().compact


def test_guard_accounts_for_the_bounds_and_reports():
    torch.manual_seed(0)
    pred = PICNNPredictor(torch.nn.Identity(), 3, 4, lower=0.0, upper=1.0).double()
    with torch.no_grad():
        pred.mean.bias.fill_(5.0)  # centre far outside the bounds: set ∩ bounds may be empty
        pred.mean.weight.zero_()
    x = torch.randn(3, 3, dtype=torch.float64)
    y0 = torch.full((3, 4), 5.0, dtype=torch.float64)
    q = pred.score(x, y0).detach() + 0.1  # the centre is inside the (unbounded-by-bounds) set
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        A, b = pred.set_params(x, q)
    assert any("guard fired" in str(w.message) for w in caught) and pred.guard_fired == 3
    S = pred.make_set()
    for i in range(3):  # after the guard every set meets the box [0, 1]^4
        v = cp.Variable(A.shape[-1])
        prob = cp.Problem(cp.Minimize(0), [A[i].detach().numpy() @ v <= b[i].detach().numpy(),
                                           v[:4] >= S.lower, v[:4] <= S.upper])
        prob.solve(solver=cp.CLARABEL)
        assert prob.status == "optimal"


def test_picnn_input_checks_name_the_argument():
    net = PICNN(3, 4, hidden=5)
    x = torch.randn(2, 3)
    with pytest.raises(ValueError, match="q contains NaN"):
        net.lift(x, float("nan"))
    with pytest.raises(ValueError, match="q contains NaN or inf"):
        net.lift(x, torch.tensor([1.0, float("inf")]))
    with pytest.raises(ValueError, match="same batch size"):
        net(x, torch.randn(3, 4))
    with pytest.raises(ValueError, match=r"x must be a \(B, 3\) tensor"):
        net(torch.randn(3), torch.randn(1, 4))
    with pytest.raises(ValueError, match=r"y must be a \(B, 4\) tensor"):
        net(x, torch.randn(4))


def test_box_contains_refuses_a_negative_radius():
    S = BoxSet(2)
    assert S.contains(np.zeros(2), np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match="box_radius must be non-negative"):
        S.contains(np.zeros(2), np.zeros(2), -np.ones(2))
