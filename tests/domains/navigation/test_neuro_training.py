"""NeuRO training on tiny houses: a few PPO updates run (GVM and the weighted sum), the
calibration uses past rollouts only, the task reward is potential-based (it telescopes), and a
resume from a chunk-boundary checkpoint gives exactly the uninterrupted run."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from tbro_domains.navigation.agents import PolicyConfig, PPOConfig
from tbro_domains.navigation.agents.neuro import NeuroConfig, NeuroPolicy
from tbro_domains.navigation.agents.neuro_acting import evaluate_neuro
from tbro_domains.navigation.agents.neuro_trainer import NeuroTrainer
from tbro_domains.navigation.agents.storage import compute_gae
from tbro_domains.navigation.train import make_env_factory

torch.set_num_threads(1)

ALPHA = 0.5  # q below most vertex scores: informative sets (see the docstring)
SMALL = PolicyConfig(hidden=16, visual_dim=16, map_dim=16, goal_dim=4, action_dim=4)
PPO = PPOConfig(num_envs=2, rollout_len=16, num_minibatches=1, epochs=1, chunk_updates=2)


def factory(task: str):
    return make_env_factory("oracleegomap", task, m=2, k=3, split="train", max_steps=12,
                            crop_size=7, env_kwargs={"size": 9, "n_train_layouts": 2,
                                                     "privileged_info": True})


def trainer(task: str, neuro: NeuroConfig, total: int = 3) -> NeuroTrainer:
    make = factory(task)
    env = make()
    torch.manual_seed(0)
    policy = NeuroPolicy(env.observation_space, 4, SMALL, neuro)
    return NeuroTrainer(make, policy, PPO, seed=1, total_updates=total)


@pytest.mark.parametrize("task,aggregator", [("smon", "gvm"), ("umon", "weighted")])
def test_a_few_updates_run_and_calibrate_from_past_rollouts(task, aggregator):
    tr = trainer(task, NeuroConfig(picnn_hidden=8, aggregator=aggregator))
    before = {k: v.clone() for k, v in tr.policy.picnn.state_dict().items()}
    rows = tr.train()
    tr.close()
    assert len(rows) == 3
    for row in rows:
        for key in ("policy_loss", "task_policy_loss", "value_loss", "task_value_loss",
                    "prediction_loss", "grad_norm", "logp_gap"):
            assert math.isfinite(row[key]), key
        assert 0.0 <= row["coverage"] <= 1.0 and row["planned_frac"] == 1.0
        assert row["plan_failures"] == 0.0
        assert 0.0 <= row["gvm_env_weight"] <= 1.0
    # the first rollout has no past: q = +inf (the whole simplex), coverage 1; each later
    # rollout acts with the q recalibrated after the previous update, on the earlier pairs only
    assert rows[0]["calib_q"] == math.inf and rows[0]["coverage"] == 1.0
    assert rows[0]["calib_n"] == 0
    for prev, row in zip(rows, rows[1:], strict=False):
        assert row["calib_q"] == prev["calib_q_next"] and math.isfinite(row["calib_q"])
        assert row["calib_n"] > prev["calib_n"]
    if aggregator == "weighted":
        assert rows[-1]["gvm_env_weight"] == pytest.approx(0.8)
    changed = [k for k, v in tr.policy.picnn.state_dict().items() if not torch.equal(v, before[k])]
    assert changed  # the PICNN trains


def test_task_reward_is_potential_based():
    """``r_task(t) = γ Φ(t+1) − Φ(t)`` inside episodes and ``−Φ(t)`` at a termination, so
    over an episode ``Σ_t γ^t r_task`` telescopes to ``−Φ(s_0)``."""
    tr = trainer("umon", NeuroConfig(picnn_hidden=8))
    tr._begin_chunk(0)
    tr.collect()
    tr.close()
    st, g = tr.storage, tr.cfg.gamma
    T, N = st.rewards.shape
    phi, r = st.potentials, st.task_rewards.double()
    inside = 0
    for i in range(N):
        length = 0
        for t in range(T):
            length = 1 if st.masks[t, i] == 0 else length + 1
            if st.dones[t, i] == 0 and t < T - 1:
                assert float(r[t, i]) == pytest.approx(g * float(phi[t + 1, i])
                                                       - float(phi[t, i]), abs=1e-5)
                inside += 1
            elif st.dones[t, i] == 1 and length < 12:  # terminated (12 is the step limit)
                assert float(r[t, i]) == pytest.approx(-float(phi[t, i]), abs=1e-5)
    assert inside >= 10
    assert float(phi.abs().max()) > 0  # the robust values are not all zero


def test_task_return_is_minus_the_potential_so_its_advantage_is_zero_for_any_policy():
    """The consequence of the telescoping: over every episode that terminates inside the
    rollout, the discounted task return from step t is exactly ``−Φ(s_t)``, whatever actions
    follow. So ``V_task^π(s) = −Φ(s)`` for every policy, ``Q_task(s, a) = V_task(s)`` and the
    task stream's true advantage is zero: on its own value head the potential-based reward
    carries no signal about the actions (README, "NeuRO pilot")."""
    limit = 40
    make = make_env_factory("oracleegomap", "umon", m=2, k=3, split="train", max_steps=limit,
                            crop_size=7, env_kwargs={"size": 9, "n_train_layouts": 2,
                                                     "privileged_info": True})
    torch.manual_seed(0)
    policy = NeuroPolicy(make().observation_space, 4, SMALL, NeuroConfig(picnn_hidden=8))
    tr = NeuroTrainer(make, policy, PPOConfig(num_envs=2, rollout_len=96, num_minibatches=1,
                                              epochs=1), seed=1, total_updates=1)
    tr._begin_chunk(0)
    tr.collect()
    tr.close()
    st, g = tr.storage, tr.cfg.gamma
    T, N = st.rewards.shape
    zeros = torch.zeros(T, N, dtype=torch.float64)
    _, ret = compute_gae(st.task_rewards.double(), zeros, st.dones.double(),
                         torch.zeros(N, dtype=torch.float64), g, 1.0)
    checked = 0
    for i in range(N):
        start = 0
        for t in range(T):
            if st.dones[t, i] == 1:
                if t - start + 1 < limit:  # ended by FOUND, not truncated at the step limit
                    for u in range(start, t + 1):
                        assert float(ret[u, i]) == pytest.approx(-float(st.potentials[u, i]),
                                                                 abs=1e-4)
                        checked += 1
                start = t + 1
    assert checked >= 5
    assert float(st.potentials.abs().max()) > 0


def test_resume_from_a_chunk_boundary_is_exact():
    neuro = NeuroConfig(picnn_hidden=8)
    full = trainer("smon", neuro, total=3)
    full.train()
    full.close()
    first = trainer("smon", neuro, total=3)
    for _ in range(2):  # one chunk
        first.train_update()
    buf = io.BytesIO()
    torch.save(first.state_dict(), buf)
    first.close()
    buf.seek(0)
    resumed = trainer("smon", neuro, total=3)
    resumed.load_state_dict(torch.load(buf, weights_only=False))
    resumed.train()
    resumed.close()
    for (k, a), b in zip(full.policy.state_dict().items(), resumed.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(a, b), k
    assert full.calibrator.q == resumed.calibrator.q
    skip = ("fps",)
    for ra, rb in zip(full.rows, resumed.rows, strict=True):
        assert {k: v for k, v in ra.items() if k not in skip} == pytest.approx(
            {k: v for k, v in rb.items() if k not in skip}, nan_ok=True)
    with pytest.raises(ValueError, match="NeuRO config"):
        trainer("smon", NeuroConfig(picnn_hidden=8, alpha=0.2)).load_state_dict(
            full.state_dict())


def test_evaluation_acts_with_the_calibrated_planner():
    tr = trainer("smon", NeuroConfig(picnn_hidden=8), total=2)
    tr.train()
    tr.close()
    assert math.isfinite(float(tr.policy.q)) and float(tr.policy.q) == tr.calibrator.q
    eps = evaluate_neuro(tr.policy, factory("smon"), episodes=3, num_envs=2, seed=0)
    assert len(eps) == 3 and all({"success", "spl", "return"} <= set(ep) for ep in eps)
    # the planner swaps at evaluation without retraining (same sets, another game) ...
    for variant in ("u_mon", "s_mon_sharp"):
        assert len(evaluate_neuro(tr.policy, factory("smon"), 2, 2, seed=0,
                                  variant=variant)) == 2
    # ... where the game fits the task: S-MON plans for one target, U-MON has two left
    with pytest.raises(ValueError, match="plans for one target"):
        evaluate_neuro(tr.policy, factory("umon"), 2, 2, seed=0, variant="s_mon_star")


def test_acting_with_the_smoothed_planner_makes_the_ratio_one_at_the_update_start():
    """With ``act_smoothed`` the behaviour policy is the one PPO differentiates: the recomputed
    log-probabilities (through the qp backend, in other batches) equal the stored ones."""
    tr = trainer("umon", NeuroConfig(picnn_hidden=8, act_smoothed=True), total=2)
    rows = tr.train()
    tr.close()
    assert all(row["logp_gap"] < 1e-6 for row in rows)
    assert rows[0]["planned_frac"] == 1.0


@pytest.mark.parametrize("ablation", ["none", "nominal_planner", "eto"])
def test_the_ppo_surrogate_reaches_the_picnn_only_through_the_planner(ablation):
    """In the update, the environment surrogate's gradient reaches the PICNN (through the
    smoothed planner, or through the nominal planner's forecast) — except for ETO, where only
    the prediction loss trains it; with λ_b = 0 it never does. (Before the first calibration
    q = +inf: every set is the whole simplex whatever the PICNN, so there is no such gradient
    yet, nor where q is above every cell's score; the rollout here acts with a calibrated q
    at α = 0.5, which makes most sets smaller than the simplex.)"""
    for weight in (0.2, 0.0):
        tr = trainer("smon", NeuroConfig(picnn_hidden=8, ablation=ablation, task_weight=weight, alpha=ALPHA),
                     total=2)
        tr.train_update()
        assert math.isfinite(tr.calibrator.q)
        tr.collect()
        if weight > 0:
            assert tr._collect_stats["sets_informative"] > 0.5
        tr.close()
        st = tr.storage
        stats = {"adv_mean": float(st.advantages.mean()), "adv_std": float(st.advantages.std()),
                 "task_adv_mean": 0.0, "task_adv_std": 1.0}
        mb = next(st.minibatches(1, torch.Generator().manual_seed(0)))
        l_env, l_task, shared, _ = tr.minibatch_losses(mb, 0.2, stats)
        params = list(tr.policy.picnn.parameters())
        grads = torch.autograd.grad(l_env, params, allow_unused=True, retain_graph=True)
        norm = sum(float(g.abs().sum()) for g in grads if g is not None)
        if weight > 0 and ablation != "eto":
            assert norm > 1e-8, ablation
        else:
            assert norm == 0.0, (ablation, weight)
        # the prediction loss trains the PICNN in every variant
        pg = torch.autograd.grad(shared, params, allow_unused=True)
        assert sum(float(g.abs().sum()) for g in pg if g is not None) > 0


@pytest.mark.parametrize("objective", ["potential", "realized"])
def test_weighted_sum_in_one_backward_pass_equals_the_aggregated_gradients(objective):
    """The weighted sum's later minibatches take one backward pass of ``w·L + shared``; that
    gradient equals ``_aggregate``'s (the two surrogates' gradients combined, plus the shared
    losses') on every parameter, the PICNN's included, on a calibrated rollout."""
    tr = trainer("smon", NeuroConfig(picnn_hidden=8, aggregator="weighted", alpha=ALPHA,
                                     task_objective=objective), total=2)
    tr.train_update()
    tr.collect()
    tr.close()
    st = tr.storage
    stats = {"adv_mean": float(st.advantages.mean()), "adv_std": float(st.advantages.std()),
             "task_adv_mean": float(st.task_advantages.mean()),
             "task_adv_std": float(st.task_advantages.std())}
    params = [p for p in tr.policy.parameters() if p.requires_grad]
    mb = next(st.minibatches(1, torch.Generator().manual_seed(0)))
    l_env, l_task, shared, _ = tr.minibatch_losses(mb, 0.2, stats)
    tr._aggregate(l_env, l_task, shared, params)
    ref = [p.grad.clone() for p in params]
    assert float(tr.last_picnn_grad[0]) > 0  # the env surrogate reaches the PICNN
    for p in params:
        p.grad = None
    l_env, l_task, shared, _ = tr.minibatch_losses(mb, 0.2, stats)
    w = tr.aggregator.weights
    (float(w[0]) * l_env + float(w[1]) * l_task + shared).backward()
    for p, g in zip(params, ref, strict=True):
        assert torch.allclose(p.grad, g, rtol=1e-5, atol=1e-7)


def test_belief_heatmap_shows_the_distribution():
    from tbro_domains.navigation.agents.neuro_render import belief_heatmap

    b = np.zeros(10)
    b[1], b[9] = 0.75, 0.25  # the cell ahead, and the outside cell
    img = belief_heatmap(b, 3, 48)
    side = 16
    ahead = img[0:side, side : 2 * side].reshape(-1, 3)
    assert (ahead == [255, 64, 64]).all()  # red by its mass: 255 * (1 - 0.75)
    assert (img[0:side, 0:side] == 255).all()  # no mass: white
    assert (img[side * 3 + 2 :, :, 1] == 191).all()  # the outside bar, 0.25
    assert (belief_heatmap(np.full(10, np.nan), 3, 48) == 160).all()  # not planned: grey
    with pytest.raises(ValueError, match="belief must have shape"):
        belief_heatmap(np.zeros(9), 3, 48)


def test_the_in_grid_gate_trains_with_the_ratio_one_at_the_update_start():
    """With ``plan_gate="in_grid"`` the update re-decides the gate with the acting parameters
    at its first minibatch, so the recomputed log-probabilities equal the stored ones; it
    plans on no more steps than the ungated agent of the same seed."""
    fracs = {}
    for gate in ("always", "in_grid"):
        tr = trainer("umon", NeuroConfig(picnn_hidden=8, alpha=ALPHA, plan_gate=gate), total=3)
        rows = tr.train()
        tr.close()
        assert all(row["logp_gap"] < 1e-6 for row in rows)
        fracs[gate] = [row["planned_frac"] for row in rows]
    assert fracs["always"][0] == 1.0  # q = +inf before the first calibration: whole simplex
    assert fracs["in_grid"][0] == 0.0  # ... which holds the outside cell: nothing planned
    assert all(g <= a for g, a in zip(fracs["in_grid"], fracs["always"], strict=True))


def test_per_module_clipping_bounds_the_network_and_neuro_gradients_each():
    """``clip_gradients``: "global" scales every gradient by one factor to a total norm of at
    most the bound; "per_module" bounds the baseline network's and NeuRO's own (PICNN, task
    head) norms each, so a large PICNN gradient leaves the network's gradient as it was."""
    from tbro_domains.navigation.agents.neuro_trainer import clip_gradients

    env = factory("smon")()
    torch.manual_seed(0)
    pol = NeuroPolicy(env.observation_space, 4, SMALL, NeuroConfig(picnn_hidden=8))
    params = list(pol.parameters())
    own = {id(p) for p in pol.neuro_parameters()}
    assert own and len(own) < len(params)

    def fill() -> None:  # the network's gradient of norm 0.3, NeuRO's of norm 3
        net = [p for p in params if id(p) not in own]
        mine = [p for p in params if id(p) in own]
        for group, norm in ((net, 0.3), (mine, 3.0)):
            total = sum(p.numel() for p in group)
            for p in group:
                p.grad = torch.full_like(p, norm / total ** 0.5)

    def norm(ids_in: bool) -> float:
        return float(sum((p.grad ** 2).sum() for p in params
                         if (id(p) in own) == ids_in) ** 0.5)

    fill()
    gn, gs = clip_gradients(pol, params, 0.5, "global")
    assert gs is None and float(gn) == pytest.approx((0.3 ** 2 + 9) ** 0.5, rel=1e-5)
    scale = 0.5 / float(gn)
    assert norm(False) == pytest.approx(0.3 * scale, rel=1e-4)  # the network's step shrinks
    assert norm(True) == pytest.approx(3.0 * scale, rel=1e-4)
    fill()
    gn, gs = clip_gradients(pol, params, 0.5, "per_module")
    assert float(gn) == pytest.approx(0.3, rel=1e-5) and float(gs) == pytest.approx(3.0, rel=1e-5)
    assert norm(False) == pytest.approx(0.3, rel=1e-4)  # below the bound: untouched
    assert norm(True) == pytest.approx(0.5, rel=1e-4)
    with pytest.raises(ValueError, match="mode"):
        clip_gradients(pol, params, 0.5, "layerwise")
    with pytest.raises(ValueError, match="grad_clip"):
        NeuroConfig(grad_clip="layerwise")
    tr = trainer("smon", NeuroConfig(picnn_hidden=8, alpha=ALPHA, grad_clip="per_module"),
                 total=2)
    rows = tr.train()
    tr.close()
    assert all(np.isfinite(r["grad_norm_neuro"]) and r["grad_norm_neuro"] > 0 for r in rows)
