"""Typed errors: cvxpy's own type where cvxpy classifies the problem, tbro's where it is ours."""

import cvxpy as cp
import pytest
import torch

import tbro
from tbro.errors import DPPError, NonAffineUncertaintyError, TbroError, UnsupportedProblemError
from tbro.layers.canonical import CanonicalProblem


def test_dpp_violation_is_cvxpys_dpp_error():
    x, p = cp.Variable(2), cp.Parameter(2)
    prob = cp.Problem(cp.Minimize(cp.multiply(p, p) @ x), [x >= 0, x <= 1])
    assert DPPError is cp.error.DPPError
    with pytest.raises(DPPError):
        tbro.RobustLayer(prob, [p], [x])
    with pytest.raises(DPPError):
        CanonicalProblem(prob, [p], [x])


def test_unsupported_cone_and_backend_mismatch_are_typed():
    x, p = cp.Variable(2), cp.Parameter(2)
    expcone = cp.Problem(cp.Minimize(p @ x - cp.sum(cp.log(x))), [x <= 1])
    with pytest.raises(UnsupportedProblemError, match="cones"):
        CanonicalProblem(expcone, [p], [x])
    soc = cp.Problem(cp.Minimize(p @ x + cp.norm(x, 2)), [x >= -1, x <= 1])
    with pytest.raises(UnsupportedProblemError):
        tbro.RobustLayer(soc, [p], [x], backend="qp")  # the QP backend takes no SOC
    assert issubclass(UnsupportedProblemError, ValueError)


def test_non_affine_uncertainty_and_grid_failures_are_tbro_errors():
    x, u = cp.Variable(3), cp.Parameter(3)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x - u)), [x >= 0])
    with pytest.raises(NonAffineUncertaintyError) as info:
        tbro.robust_counterpart(prob, uncertain=u, uset=tbro.BoxSet(3))
    assert isinstance(info.value, TbroError)
    assert issubclass(tbro.IncompleteGridError, TbroError)
    assert issubclass(tbro.layers.SolverFailure, TbroError)


def test_bad_arguments_name_the_argument():
    task = tbro.RobustTask(lambda: None, lambda y, r, x: y)
    with pytest.raises(TypeError, match="uset"):
        task.decide("box", (torch.zeros(3), torch.ones(3)))
    with pytest.raises(TypeError, match="nominal"):
        task.decide(tbro.BoxSet(3), (torch.zeros(3), torch.ones(3)))
    with pytest.raises(ValueError, match="alphas"):
        tbro.SupervisedConfig(alphas=(1.5,))
    with pytest.raises(ValueError, match="sets"):
        tbro.SupervisedConfig(sets=("sphere",))
    with pytest.raises(ValueError, match="e2e_batch_size"):
        tbro.SupervisedConfig(e2e_batch_size=-1)
