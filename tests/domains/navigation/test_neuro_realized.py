"""NeuRO's decision-focused task objective: the plan's realized search cost at the true target
cells equals its hand-computed value, is bounded by the robust value when the sets cover the
truth, and its gradient reaches the PICNN through the smoothed planner (= finite differences) —
except under ETO, where the trainer falls back to the environment surrogate alone."""

from __future__ import annotations

import math

import pytest
import torch

from tbro_domains.navigation.agents.neuro import NeuroConfig, make_planner, plan_steps
from tbro_domains.navigation.path_library import PathLibrary
from tbro_domains.navigation.planner import NominalPlanner

from .test_neuro import tiny_instance
from .test_neuro_training import ALPHA, trainer

torch.set_num_threads(1)


def test_realized_cost_is_the_plans_search_cost_at_the_true_cells():
    lib = PathLibrary(3, 4, gamma=0.99)
    planner = NominalPlanner(lib, variant="u_mon", block_penalty=2.0)
    gen = torch.Generator().manual_seed(0)
    B, K, V = 3, lib.K, lib.V
    lam = torch.softmax(torch.randn(B, K, generator=gen, dtype=torch.float64), 1)
    cells = torch.tensor([[0, 4], [7, -1], [V - 1, 2]])
    blocked = torch.zeros(B, V, dtype=torch.float64)
    blocked[0, 1] = 1.0
    W = torch.as_tensor(lib.W)
    visits = torch.as_tensor(lib.visits.toarray())
    got = planner.realized_cost(lam, cells, blocked)
    for b in range(B):
        want = 0.0
        for k in range(K):
            cost = 2.0 * float(blocked[b] @ visits[k])
            cost += sum(float(W[k, c]) for c in cells[b].tolist() if c >= 0)
            want += float(lam[b, k]) * cost
        assert float(got[b]) == pytest.approx(want, rel=1e-12)
    # a pure strategy on path k pays W[k, c]: the discounted time the target at c stays unseen
    k = 5
    pure = torch.zeros(1, K, dtype=torch.float64)
    pure[0, k] = 1.0
    assert float(planner.realized_cost(pure, torch.tensor([[4]]))) == pytest.approx(float(W[k, 4]))
    with pytest.raises(ValueError, match="cells must be in"):
        planner.realized_cost(lam, torch.tensor([[0, V]] * B))
    with pytest.raises(ValueError, match="cells must have shape"):
        planner.realized_cost(lam, torch.tensor([0, 1, 2]))
    with pytest.raises(ValueError, match="lam must have"):
        planner.realized_cost(lam[:, :-1], cells)


def test_the_robust_value_bounds_the_realized_cost_when_the_sets_cover_the_truth():
    """Exact LP: value = min_λ Σ_i max_{m ∈ Ω_i} (Wᵀλ)ᵀm + cᵀλ ≥ J(λ*, e_c) whenever each true
    vertex e_c is in its set (score ≤ q); and it can fail where it is not covered."""
    pol, feats, cats, blocked, pi_net, _ = tiny_instance(2, M=4, seed=3)
    planner = make_planner(pol.neuro, pol.picnn, "umon", smooth=False)
    with torch.no_grad():
        G = pol.cell_scores(pol.target_features(feats, cats)).view(4, 2, -1)
        inner = G[..., :-1]  # the game is on the grid's cells (outside_in_game=False)
        cells = inner.argmin(-1)  # the most likely in-grid cell of each target
        q = float(G.gather(-1, cells.unsqueeze(-1)).max()) + 1e-6  # every true vertex covered
        tp = plan_steps(pol, planner, feats, cats, blocked, pi_net, q, cells=cells)
    assert bool(tp.ok.all())
    assert bool((tp.value >= tp.realized - 1e-7).all())
    assert float((tp.value - tp.realized).max()) > 1e-3  # a real gap: the sets are not points


def test_realized_objective_gradient_reaches_the_picnn_and_matches_finite_differences(
        fd_check_largest):
    pol, feats, cats, blocked, pi_net, q = tiny_instance(1, M=2, seed=5)
    planner = make_planner(pol.neuro, pol.picnn, "smon", smooth=True)
    cells = torch.tensor([[2], [6]])

    def objective() -> torch.Tensor:
        return plan_steps(pol, planner, feats, cats, blocked, pi_net, q, cells=cells).realized.sum()

    pol.zero_grad()
    objective().backward()
    grads = {n: p.grad for n, p in pol.picnn.named_parameters() if p.grad is not None}
    assert sum(float(g.abs().sum()) for g in grads.values()) > 1e-6
    checked = fd_check_largest(pol.picnn, objective, grads)
    assert checked >= 3
    # ETO computes the same cost without a graph
    tp = plan_steps(pol, planner, feats, cats, blocked, pi_net, q, task_gradient=False,
                    cells=cells)
    assert not tp.realized.requires_grad
    assert float(tp.realized.sum()) == pytest.approx(float(objective()), rel=1e-10)
    with pytest.raises(ValueError, match="cells must have shape"):
        plan_steps(pol, planner, feats, cats, blocked, pi_net, q, cells=cells[:1])


@pytest.mark.parametrize("ablation", ["none", "eto"])
def test_the_trainer_aggregates_the_realized_loss_and_eto_falls_back_to_the_env_surrogate(ablation):
    nc = NeuroConfig(picnn_hidden=8, alpha=ALPHA, task_objective="realized", ablation=ablation)
    tr = trainer("smon", nc, total=2)
    tr.train_update()
    tr.collect()
    tr.close()
    st = tr.storage
    stats = {"adv_mean": float(st.advantages.mean()), "adv_std": float(st.advantages.std()),
             "task_adv_mean": 0.0, "task_adv_std": 1.0}
    mb = next(st.minibatches(1, torch.Generator().manual_seed(0)))
    l_env, l_task, shared, logs = tr.minibatch_losses(mb, 0.2, stats)
    assert math.isfinite(float(logs["task_realized"])) and float(l_task) == float(
        logs["task_realized"])
    picnn = list(tr.policy.picnn.parameters())
    g = torch.autograd.grad(l_task, picnn, allow_unused=True, retain_graph=True)
    norm = sum(float(x.abs().sum()) for x in g if x is not None)
    params = [p for p in tr.policy.parameters() if p.requires_grad]
    tr._aggregate(l_env, l_task, shared, params)
    if ablation == "eto":
        assert norm == 0.0
        assert tr.last_weights.tolist() == [1.0, 0.0]  # not GVM's min-norm point of {g, 0} = 0
    else:
        assert norm > 1e-8
        assert 0.0 <= float(tr.last_weights[0]) <= 1.0
    assert any(p.grad is not None and bool(p.grad.any()) for p in params)


def test_task_objective_is_a_checked_config_key():
    with pytest.raises(ValueError, match="task_objective"):
        NeuroConfig(task_objective="robust")
