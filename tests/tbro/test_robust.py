"""The robust-counterpart builder: matches hand derivations and the inner max; refuses bad input."""

import cvxpy as cp
import numpy as np
import pytest

from tbro import BoxSet, EllipsoidSet, NonAffineUncertaintyError, robust_counterpart


def _set_values(S, values):
    for p, v in zip(S.parameters, values, strict=True):
        p.value = v


def test_box_robust_lp_matches_hand_derivation():
    rng = np.random.default_rng(0)
    n = 6
    x = cp.Variable(n)
    u = cp.Parameter(n, name="u")
    nominal = cp.Problem(cp.Minimize(u @ x), [cp.sum(x) == 1, x >= -1, x <= 2])
    S = BoxSet(n)
    rp = robust_counterpart(nominal, u, S)
    c, r = rng.normal(size=n), rng.uniform(0, 1, size=n)
    _set_values(S, [c, r])
    rp.problem.solve(solver=cp.CLARABEL)
    xh = cp.Variable(n)
    hand = cp.Problem(cp.Minimize(c @ xh + r @ cp.abs(xh)), [cp.sum(xh) == 1, xh >= -1, xh <= 2])
    hand.solve(solver=cp.CLARABEL)
    assert rp.problem.value == pytest.approx(hand.value, abs=1e-6)
    assert rp.n_occurrences == 1
    assert "box_radius" in rp.show()


def test_ellipsoid_robust_constraint_matches_hand_derivation():
    rng = np.random.default_rng(1)
    n = 4
    x = cp.Variable(n)
    a = cp.Parameter(n, name="a")
    cost = rng.normal(size=n)
    nominal = cp.Problem(cp.Minimize(cost @ x), [a @ x <= 1, cp.norm(x, "inf") <= 3])
    S = EllipsoidSet(n)
    rp = robust_counterpart(nominal, a, S)
    mu, L = rng.normal(size=n), 0.3 * rng.normal(size=(n, n))
    _set_values(S, [mu, L])
    rp.problem.solve(solver=cp.CLARABEL)
    xh = cp.Variable(n)
    hand = cp.Problem(cp.Minimize(cost @ xh),
                      [mu @ xh + cp.norm(L.T @ xh, 2) <= 1, cp.norm(xh, "inf") <= 3])
    hand.solve(solver=cp.CLARABEL)
    assert rp.problem.value == pytest.approx(hand.value, abs=1e-5)
    # the robust solution is feasible for the worst-case a in the set
    worst, _ = S.primal_max(x.value, mu, L)
    assert worst <= 1 + 1e-5


@pytest.mark.parametrize("make_set", [lambda n: BoxSet(n), lambda n: EllipsoidSet(n)])
def test_robust_value_equals_inner_max_at_the_solution(make_set):
    """Objective with u in two terms (u @ x and (u + 1) @ y): value = f0 + max_u over the set."""
    rng = np.random.default_rng(2)
    n = 3
    x, y = cp.Variable(n), cp.Variable(n)
    u = cp.Parameter(n, name="u")
    f0 = 0.5 * cp.sum_squares(x) + 0.2 * cp.sum_squares(y)
    nominal = cp.Problem(cp.Minimize(u @ x + (u + 1) @ y + f0), [cp.sum(x + y) == 1])
    S = make_set(n)
    rp = robust_counterpart(nominal, u, S)
    values = [rng.normal(size=n), rng.uniform(0.2, 1, size=n) if isinstance(S, BoxSet)
              else 0.5 * rng.normal(size=(n, n))]
    _set_values(S, values)
    rp.problem.solve(solver=cp.CLARABEL)
    inner, _ = S.primal_max(x.value + y.value, *values)
    direct = inner + np.sum(y.value) + f0.value
    assert rp.problem.value == pytest.approx(direct, abs=1e-5)
    assert rp.problem.is_dpp()


def test_maximize_takes_the_worst_case_minimum():
    n = 2
    x = cp.Variable(n)
    u = cp.Parameter(n, name="u")
    nominal = cp.Problem(cp.Maximize(u @ x), [x >= 0, cp.sum(x) <= 1])
    S = BoxSet(n)
    rp = robust_counterpart(nominal, u, S)
    _set_values(S, [np.array([1.0, 0.8]), np.array([0.5, 0.1])])
    rp.problem.solve(solver=cp.CLARABEL)
    assert rp.problem.value == pytest.approx(0.7, abs=1e-6)   # worst of item 2: 0.8 - 0.1


def test_non_affine_occurrences_are_refused_with_the_expression():
    x = cp.Variable(2)
    u = cp.Parameter(2, name="u")
    with pytest.raises(NonAffineUncertaintyError, match="non-affine expression"):
        robust_counterpart(cp.Problem(cp.Minimize(cp.square(u @ x))), u, BoxSet(2))
    with pytest.raises(NonAffineUncertaintyError, match="non-linearly"):
        robust_counterpart(cp.Problem(cp.Minimize(cp.multiply(u, u) @ x), [x >= 0]), u, BoxSet(2))
    with pytest.raises(NonAffineUncertaintyError, match="Equality"):
        robust_counterpart(cp.Problem(cp.Minimize(cp.sum(x)), [u @ x == 1]), u, BoxSet(2))


def test_bad_arguments():
    x = cp.Variable(2)
    u, v = cp.Parameter(2, name="u"), cp.Parameter(3, name="v")
    prob = cp.Problem(cp.Minimize(u @ x), [x >= 0])
    with pytest.raises(ValueError, match="size"):
        robust_counterpart(prob, u, BoxSet(3))
    with pytest.raises(ValueError, match="does not appear"):
        robust_counterpart(prob, v, BoxSet(3))
    with pytest.raises(TypeError, match="uset"):
        robust_counterpart(prob, u, "box")


def test_sum_of_a_vector_expression_with_affine_uncertain_terms():
    """``sum(multiply(u, x) + 0.1 square(x))``: u enters affinely inside the sum."""
    n = 4
    x, u = cp.Variable(n), cp.Parameter(n)
    prob = cp.Problem(cp.Minimize(cp.sum(cp.multiply(u, x) + 0.1 * cp.square(x) + 1.0)),
                      [x >= -1, x <= 1])
    S = BoxSet(n)
    rp = robust_counterpart(prob, u, S)
    rng = np.random.default_rng(0)
    c, r = rng.normal(size=n), rng.uniform(0.1, 1.0, size=n)
    S.center.value, S.radius.value = c, r
    rp.problem.solve(solver=cp.CLARABEL)
    y = cp.Variable(n)
    hand = cp.Problem(cp.Minimize(c @ y + r @ cp.abs(y) + 0.1 * cp.sum_squares(y) + n),
                      [y >= -1, y <= 1])
    hand.solve(solver=cp.CLARABEL)
    assert rp.problem.value == pytest.approx(hand.value, abs=1e-7)


def test_several_uncertain_parameters_and_robustifying_a_counterpart_again():
    n = 3
    x, u, w = cp.Variable(n), cp.Parameter(n, name="u"), cp.Parameter(n, name="w")
    prob = cp.Problem(cp.Minimize(u @ x + cp.sum_squares(x - 0.3)), [w @ x <= 0.5, x >= -1])
    s1, s2 = BoxSet(n, name="s1"), BoxSet(n, name="s2")
    both = robust_counterpart(prob, [u, w], [s1, s2])
    again = robust_counterpart(robust_counterpart(prob, u, s1).problem, w, s2)
    assert [p.name() for p in both.parameters] == ["s1_center", "s1_radius", "s2_center",
                                                   "s2_radius"]
    assert both.n_occurrences == 2 and "'u'" in both.show() and "'w'" in both.show()
    rng = np.random.default_rng(1)
    vals = [rng.normal(size=n), rng.uniform(0.1, 0.5, n), rng.normal(size=n),
            rng.uniform(0.1, 0.5, n)]
    for p, v in zip([s1.center, s1.radius, s2.center, s2.radius], vals, strict=True):
        p.value = v
    both.problem.solve(solver=cp.CLARABEL)
    again.problem.solve(solver=cp.CLARABEL)
    y = cp.Variable(n)
    hand = cp.Problem(cp.Minimize(vals[0] @ y + vals[1] @ cp.abs(y) + cp.sum_squares(y - 0.3)),
                      [vals[2] @ y + vals[3] @ cp.abs(y) <= 0.5, y >= -1])
    hand.solve(solver=cp.CLARABEL)
    assert both.problem.value == pytest.approx(hand.value, abs=1e-7)
    assert again.problem.value == pytest.approx(hand.value, abs=1e-7)
    with pytest.raises(ValueError, match="equal, non-zero length"):
        robust_counterpart(prob, [u, w], [s1])
    with pytest.raises(ValueError, match="twice"):
        robust_counterpart(prob, [u, u], [s1, s2])
