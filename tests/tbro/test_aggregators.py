"""GVM (MGDA min-norm direction) and WeightedSum: the defining properties."""

import itertools

import numpy as np
import pytest
import torch

from tbro import GVM, WeightedSum, min_norm_weights


def _brute_force_min_norm(G: torch.Tensor, grid: int = 2001) -> float:
    a = torch.linspace(0, 1, grid, dtype=torch.float64)
    d = a[:, None] * G[0] + (1 - a[:, None]) * G[1]
    return float(d.norm(dim=1).min())


def test_single_objective_returns_its_gradient():
    g = torch.randn(1, 7, dtype=torch.float64)
    assert torch.allclose(GVM().combine(g), g[0])


@pytest.mark.parametrize("seed", range(6))
def test_two_objectives_min_norm_and_non_conflicting(seed):
    G = torch.randn(2, 5, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    G[1] = -0.6 * G[0] + 0.5 * G[1]  # make them conflict
    d = GVM().combine(G)
    assert float(d.norm()) == pytest.approx(_brute_force_min_norm(G), abs=1e-3)
    assert bool((G @ d >= -1e-10).all())
    assert float(d.norm()) <= float(G.norm(dim=1).min()) + 1e-12


@pytest.mark.parametrize("k", [3, 4])
def test_many_objectives_kkt_and_order_invariance(k):
    rng = np.random.default_rng(k)
    G = torch.from_numpy(rng.normal(size=(k, 6)))
    d = GVM().combine(G)
    # KKT of min ‖Gᵀa‖ over the simplex: g_iᵀd ≥ ‖d‖² with equality where a_i > 0
    a = min_norm_weights(G)
    prods = G @ d
    assert bool((prods >= float(d @ d) - 1e-6).all())
    assert torch.allclose(prods[a > 1e-6], torch.full_like(prods[a > 1e-6], float(d @ d)), atol=1e-5)
    for perm in itertools.permutations(range(k)):
        assert torch.allclose(GVM().combine(G[list(perm)]), d, atol=1e-6)


def test_pareto_stationary_gives_zero():
    g = torch.tensor([[1.0, 2.0], [-1.0, -2.0]], dtype=torch.float64)
    assert float(GVM().combine(g).norm()) == pytest.approx(0.0, abs=1e-12)


def test_backward_writes_grads_from_autograd_grad():
    w = torch.nn.Parameter(torch.tensor([1.0, -2.0], dtype=torch.float64))
    l1, l2 = (w**2).sum(), (3 * w).sum()
    WeightedSum([0.8, 0.2]).backward([l1, l2], [w])
    assert torch.allclose(w.grad, 0.8 * 2 * w.detach() + 0.2 * 3)
    w.grad = None
    l1, l2 = (w**2).sum(), (3 * w).sum()
    d = GVM().backward([l1, l2], [w])
    assert torch.allclose(w.grad, d)
    with pytest.raises(ValueError, match="weights"):
        WeightedSum([1.0]).combine(torch.randn(2, 3))


# Reusable property checks (TorchJD style): each takes an aggregator factory and a gradient matrix.
def _check_permutation_invariance(make, G, weights):
    d = make(weights).combine(G)
    for perm in itertools.permutations(range(G.shape[0])):
        w = None if weights is None else [weights[i] for i in perm]
        assert torch.allclose(make(w).combine(G[list(perm)]), d, atol=1e-6)


def _check_positive_homogeneity(make, G, weights):
    d = make(weights).combine(G)
    for c in (0.1, 3.0):
        assert torch.allclose(make(weights).combine(c * G), c * d, atol=1e-6)


def _check_non_conflicting(make, G, weights):
    d = make(weights).combine(G)
    assert bool((G @ d >= -1e-9).all())


AGGS = {"weighted": lambda w: WeightedSum(w if w is not None else [1.0, 1.0, 1.0]),
        "gvm": lambda w: GVM(w)}


@pytest.mark.parametrize("name", ["weighted", "gvm"])
@pytest.mark.parametrize("weights", [None, [0.8, 0.15, 0.05]])
def test_aggregator_properties(name, weights):
    rng = np.random.default_rng(3)
    G = torch.from_numpy(rng.normal(size=(3, 5)))
    G[1] = -0.7 * G[0] + 0.3 * G[1]  # conflicting objectives
    _check_permutation_invariance(AGGS[name], G, weights)
    _check_positive_homogeneity(AGGS[name], G, weights)
    if name == "gvm":  # the min-norm direction never increases any objective
        _check_non_conflicting(AGGS[name], G, weights)


def test_gvm_uses_its_goal_weights():
    G = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(GVM().combine(G), torch.tensor([0.5, 0.5], dtype=torch.float64))
    # weighted: min-norm of conv{0.8 e1, 0.2 e2} = (0.8·0.2², 0.2·0.8²) / (0.8² + 0.2²)
    d = GVM([0.8, 0.2]).combine(G)
    want = torch.tensor([0.8 * 0.04, 0.2 * 0.64], dtype=torch.float64) / 0.68
    assert torch.allclose(d, want, atol=1e-9)
    from tbro.aggregators import make_aggregator

    agg = make_aggregator("gvm", [0.8, 0.2])
    assert torch.allclose(agg.combine(G), want, atol=1e-9)
    with pytest.raises(ValueError, match="positive"):
        GVM([0.5, -0.5])
    with pytest.raises(ValueError, match="aggregator must be one of"):
        make_aggregator("mean", [1.0])
