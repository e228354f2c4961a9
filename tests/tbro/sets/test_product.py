"""Product sets and product predictors: support = sum of block supports, zero blocks are free,
one normalised threshold describes exactly the product of the block sets."""

import warnings

import cvxpy as cp
import numpy as np
import pytest
import torch
from torch import nn

from tbro import (
    PICNN,
    BoxPredictor,
    BoxSet,
    ConformalCalibrator,
    PICNNPredictor,
    PICNNSet,
    ProductPredictor,
    ProductSet,
    QuantileBandPredictor,
    robust_counterpart,
)


def _picnn_values(n, seed):
    torch.manual_seed(seed)
    g = PICNN(2, n, hidden=5, n_layers=2, y_in_output=False, eps=0.3).double()
    x = torch.randn(1, 2, dtype=torch.float64)
    q = float(g(x, torch.zeros(1, n, dtype=torch.float64)).detach()) + 1.0
    lift = g.lift(x, q)
    S = PICNNSet(n, lift.n_rows, lift.n_aux, compact=True)
    return S, [lift.A[0].detach().numpy(), lift.b[0].detach().numpy()]


def _product(seed):
    rng = np.random.default_rng(seed)
    P, pv = _picnn_values(3, seed)
    B = BoxSet(4)
    bv = [rng.normal(size=4), rng.uniform(0.1, 1.5, size=4)]
    return ProductSet([P, B]), pv + bv, rng


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_product_support_equals_the_primal_max_and_the_sum_of_block_supports(seed):
    S, values, rng = _product(seed)
    for p, v in zip(S.parameters, values, strict=True):
        p.value = v
    z = rng.normal(size=S.n)
    primal, u = S.primal_max(z, *values)
    zv = cp.Variable(S.n)
    h, cons = S.support(zv)
    dual = cp.Problem(cp.Minimize(h), [*cons, zv == z]).solve(solver=cp.CLARABEL)
    blocks = sum(s.primal_max(z[sl], *vals)[0] for s, sl, vals in
                 zip(S.sets, S.blocks(), [values[:2], values[2:]], strict=True))
    assert dual == pytest.approx(primal, rel=1e-5, abs=1e-5)
    assert primal == pytest.approx(blocks, rel=1e-5, abs=1e-5)
    assert S.contains(u, *values, tol=1e-5)
    far = u.copy()
    far[-1] += 10.0  # outside the box block
    assert not S.contains(far, *values)


def test_a_constraint_on_one_block_adds_no_variables_of_the_other():
    """Robustifying ``a ᵀ u_box ≤ x`` over PICNN × box creates no PICNN dual and, the direction
    being constant, no box variables either; the worst case is the box's closed form."""
    S, values, _ = _product(0)
    u = cp.Parameter(S.n)
    x = cp.Variable()
    a = np.array([0.0, 0.0, 0.0, 1.0, -2.0, 0.5, 0.0])
    prob = cp.Problem(cp.Minimize(x), [a @ u <= x, x >= -100])
    rp = robust_counterpart(prob, u, S)
    assert rp.problem.variables() == [x]
    for p, v in zip(rp.uset.parameters, values, strict=True):
        p.value = v
    rp.problem.solve(solver=cp.CLARABEL)
    c, r = values[2], values[3]
    assert x.value == pytest.approx(c @ a[3:] + r @ np.abs(a[3:]), abs=1e-6)


def test_product_image_params_map_each_block():
    S, values, rng = _product(1)
    shift, scale = rng.normal(size=S.n), rng.uniform(0.5, 2.0, size=S.n)
    img = S.image(shift, scale)
    mapped = [t.numpy() for t in S.image_params([torch.tensor(v) for v in values],
                                                torch.tensor(shift), torch.tensor(scale))]
    u = S.primal_max(rng.normal(size=S.n), *values)[1]
    assert img.contains(shift + scale * u, *mapped, tol=1e-5)


def test_product_set_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one"):
        ProductSet([])
    b = BoxSet(2)
    with pytest.raises(ValueError, match="share"):
        ProductSet([b, b])
    with pytest.raises(TypeError, match="UncertaintySets"):
        ProductSet([b, "box"])
    S, values, _ = _product(0)
    with pytest.raises(ValueError, match="parameter values"):
        S.contains(np.zeros(S.n), *values[:3])


def _product_predictor(box_cls=BoxPredictor, **kw):
    torch.manual_seed(0)
    return ProductPredictor.build(nn.Linear(3, 4), 4, [
        (PICNNPredictor, 2, {"hidden": 4}), (box_cls, 3, kw)]).double()


def test_product_membership_agrees_with_the_normalised_score():
    model = _product_predictor()
    x = torch.randn(40, 3, dtype=torch.float64)
    y = torch.randn(40, 5, dtype=torch.float64)
    model.train()
    model.pred_loss(x, y)  # sets the block-score normalisation from these (training) data
    model.eval()
    assert int(model.score_seen) == 1 and not torch.allclose(model.score_scale,
                                                             torch.ones(2, dtype=torch.float64))
    picnn = model.parts[0]
    with torch.no_grad():
        s = model.score(x, y)
        q = float(s.median())
        # members whose PICNN block has its centre outside the block's set: there the
        # non-emptiness guard raises that block's threshold (and warns), so the set only grows
        f = model.features(x)
        mu = picnn.mean(f)
        guarded = (picnn.picnn(f, torch.zeros_like(mu)) > model.block_thresholds(q)[0]).numpy()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            params = model.set_params(x, q)
    assert picnn.guard_fired == int(guarded.sum()) < 5
    assert len([w for w in caught if "guard fired" in str(w.message)]) == int(guarded.any())
    S = model.make_set()
    for i in range(40):
        inside = S.contains(y[i].numpy(), *[p[i].numpy() for p in params], tol=1e-7)
        if abs(float(s[i]) - q) > 1e-6:
            if guarded[i]:
                assert inside or not bool(s[i] <= q), (i, float(s[i]), q)
            else:
                assert inside == bool(s[i] <= q), (i, float(s[i]), q)


def test_score_normalisation_moves_only_in_training_mode_pred_loss():
    model = _product_predictor()
    x, y = torch.randn(20, 3, dtype=torch.float64), torch.randn(20, 5, dtype=torch.float64)
    model.eval()
    model.pred_loss(x, y)
    model.score(x, y)
    assert int(model.score_seen) == 0
    model.train()
    model.score(x, y)  # scoring (as calibration inside E2E does) leaves the statistics alone
    assert int(model.score_seen) == 0
    model.pred_loss(x, y)
    before = model.score_shift.clone()
    model.pred_loss(x + 1.0, y)
    assert int(model.score_seen) == 2 and not torch.equal(before, model.score_shift)


def test_product_coverage_is_within_the_conformal_bounds():
    """Split conformal on the max-normalised score covers the product at 1 − α."""
    model = _product_predictor()
    rng = np.random.default_rng(3)
    model.train()
    xt = torch.tensor(rng.normal(size=(200, 3)))
    model.pred_loss(xt, torch.tensor(rng.normal(size=(200, 5))))
    model.eval()
    alpha, n, covs = 0.1, 59, []
    with torch.no_grad():
        for _ in range(150):
            x = torch.tensor(rng.normal(size=(n + 100, 3)))
            y = torch.tensor(rng.standard_t(5, size=(n + 100, 5)))
            cal = ConformalCalibrator(alpha)
            cal.calibrate(model.score(x[:n], y[:n]))
            covs.append(cal.coverage(model.score(x[n:], y[n:])))
    lo, hi = cal.bounds
    m, se = float(np.mean(covs)), float(np.std(covs) / np.sqrt(len(covs)))
    assert lo - 3 * se <= m <= hi + 3 * se, (m, lo, hi)


def test_product_at_level_shares_parameters_with_quantile_parts():
    model = ProductPredictor.build(nn.Identity(), 3, [
        (BoxPredictor, 2, {}), (QuantileBandPredictor, 2, {"alphas": (0.1, 0.2)})]).double()
    assert model.at_level(0.1) is model
    view = model.at_level(0.2)
    assert view is not model and view.parts[1].level_index == 1
    assert model.parts[1].level_index == 0
    assert {id(p) for p in view.parameters()} == {id(p) for p in model.parameters()}
    assert view.score_shift is model.score_shift


def test_product_predictor_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one"):
        ProductPredictor(nn.Identity(), 3, [])
    with pytest.raises(ValueError, match="feat_dim"):
        ProductPredictor(nn.Identity(), 3, [BoxPredictor(nn.Identity(), 4, 2)])
    model = _product_predictor()
    with pytest.raises(ValueError, match="5 columns"):
        model.score(torch.randn(2, 3, dtype=torch.float64), torch.randn(2, 4, dtype=torch.float64))
