"""The NeuRO agent: the mixture is a distribution whose log-probability reaches the PICNN through
the planner (equal to finite differences), λ_b = 0 is the baseline agent exactly, and goals land
in the planning cells a hand check says."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tbro_domains.navigation.agents import NavPolicy, PolicyConfig, PPOConfig, PPOTrainer
from tbro_domains.navigation.agents.neuro import (
    NeuroConfig,
    NeuroPolicy,
    clamp_threshold,
    make_planner,
    mixture,
    mixture_log_prob,
    plan_steps,
    target_slots,
)
from tbro_domains.navigation.agents.neuro_trainer import NeuroTrainer
from tbro_domains.navigation.env.multion import MAP_OBJECTS, MAP_WALL, MultiONEnv
from tbro_domains.navigation.planning_grid import blocked_cells, goal_cells
from tbro_domains.navigation.train import make_env_factory

torch.set_num_threads(1)

SMALL = PolicyConfig(hidden=16, visual_dim=16, map_dim=16, goal_dim=4, action_dim=4)


def factory(task: str = "smon", privileged: bool = True, m: int = 2):
    return make_env_factory("oracleegomap", task, m=m, k=3, split="train", max_steps=12,
                            crop_size=7, env_kwargs={"size": 9, "n_train_layouts": 2,
                                                     "privileged_info": privileged})


def neuro_policy(neuro: NeuroConfig, seed: int = 0, task: str = "smon") -> NeuroPolicy:
    env = factory(task)()
    torch.manual_seed(seed)
    return NeuroPolicy(env.observation_space, 4, SMALL, neuro)


# ------------------------------------------------------------------ the mixture and its gradient
def tiny_instance(n_slots: int = 1, M: int = 2, seed: int = 3):
    """A double-precision NeuRO policy and M planning steps with a finite q inside the range of
    the targets' cell scores (so the threshold clamp is inactive)."""
    pol = neuro_policy(NeuroConfig(picnn_hidden=4, temperature=0.1), seed=seed,
                       task="umon" if n_slots > 1 else "smon").double()
    gen = torch.Generator().manual_seed(seed)
    feats = torch.randn(M, pol.cfg.hidden, generator=gen, dtype=torch.float64)
    cats = torch.stack([torch.randperm(3, generator=gen)[:n_slots] for _ in range(M)])
    blocked = torch.zeros(M, pol.n_cells, dtype=torch.float64)
    pi_net = torch.softmax(torch.randn(M, 4, generator=gen, dtype=torch.float64), -1)
    with torch.no_grad():
        G = pol.cell_scores(pol.target_features(feats, cats))
        q = float(G.median())
        assert bool((clamp_threshold(q, G) == q).any())
    return pol, feats, cats, blocked, pi_net, q


@pytest.mark.parametrize("n_slots", [1, 2])
def test_mixture_is_a_distribution(n_slots):
    pol, feats, cats, blocked, pi_net, q = tiny_instance(n_slots, M=3)
    for smooth in (False, True):
        planner = make_planner(pol.neuro, pol.picnn, "umon" if n_slots > 1 else "smon", smooth)
        with torch.no_grad():
            tp = plan_steps(pol, planner, feats, cats, blocked, pi_net, q)
        assert bool(tp.ok.all())
        for lam in (0.0, 0.2, 0.9):
            mix = mixture(pi_net, tp.pi_task, lam, torch.ones(3, dtype=torch.bool))
            assert bool((mix >= 0).all())
            assert torch.allclose(mix.sum(-1), torch.ones(3, dtype=torch.float64), atol=1e-12)
        assert torch.allclose(tp.pi_task.sum(-1), torch.ones(3, dtype=torch.float64),
                              atol=1e-9)
        if not smooth:  # nature's worst cases (exact LP) are distributions over the V cells
            assert torch.allclose(tp.beliefs.sum(-1),
                                  torch.ones(3, n_slots, dtype=torch.float64), atol=1e-8)


def test_log_probability_gradient_reaches_the_picnn_and_matches_finite_differences(
        fd_check_largest):
    # seed 5: nature's worst cell is cut off by the set, so its boundary (the PICNN) binds; where
    # the worst vertex is inside the set (seed 3), the gradient is zero, and rightly so
    pol, feats, cats, blocked, pi_net, q = tiny_instance(1, M=2, seed=5)
    planner = make_planner(pol.neuro, pol.picnn, "smon", smooth=True)
    actions = torch.tensor([1, 2])
    planned = torch.ones(2, dtype=torch.bool)
    logits = pi_net.log()

    def objective() -> torch.Tensor:
        tp = plan_steps(pol, planner, feats, cats, blocked, pi_net, q)
        return mixture_log_prob(logits, tp.pi_task, 0.4, planned, actions).sum()

    pol.zero_grad()
    objective().backward()
    grads = {n: p.grad for n, p in pol.picnn.named_parameters()}
    assert sum(float(g.abs().sum()) for g in grads.values() if g is not None) > 1e-6
    # the base network gets none (the features are fixed inputs here)
    assert all(p.grad is None for n, p in pol.named_parameters() if not n.startswith("picnn"))
    # the three parameter tensors with the largest derivatives (the planner's gradient path
    # runs through the lift's rows; some tensors only shape non-binding rows here). Step 1e-4:
    # the objective goes through the planner's solves, accurate to ~1e-10, so a central
    # difference carries ~1e-10 / h of noise — at h = 1e-5 that is ~5e-6, above the tolerance
    # for the 3e-3 derivative of x_path.1.bias[2] (seen with today's solver builds: -0.002848
    # against -0.002853); at h = 1e-4 and 1e-3 the difference matches it to 1e-4 relative.
    checked = fd_check_largest(pol.picnn, objective, grads, h=1e-4)
    assert checked >= 3  # non-trivial derivatives were compared
    assert max(float(g.abs().max()) for g in grads.values() if g is not None) > 0.1


def test_a_deferred_stay_and_the_fallback_keep_the_mixture_exact():
    pol, feats, cats, blocked, pi_net, q = tiny_instance(1, M=2)
    planner = make_planner(pol.neuro, pol.picnn, "smon", smooth=False)
    cats = cats.clone()
    cats[1] = -1  # no remaining target: nothing to plan, π_task = π_net
    with torch.no_grad():
        tp = plan_steps(pol, planner, feats, cats, blocked, pi_net, q)
    assert bool(tp.ok[0]) and not bool(tp.ok[1])
    assert torch.equal(tp.pi_task[1], pi_net[1]) and float(tp.value[1]) == 0.0
    planned = torch.tensor([True, False])
    mix = mixture(pi_net, tp.pi_task, 0.3, planned)
    assert torch.equal(mix[1], pi_net[1])


# ------------------------------------------------------------------ λ_b = 0 is the baseline
def test_zero_task_weight_reproduces_the_baseline_agent_exactly():
    cfg = PPOConfig(num_envs=2, rollout_len=24, num_minibatches=1, epochs=1)
    torch.manual_seed(0)
    env = factory(privileged=False)()
    base = NavPolicy(env.observation_space, 4, "oracleegomap", SMALL)
    neuro = neuro_policy(NeuroConfig(task_weight=0.0), seed=0)
    nstate = neuro.state_dict()
    for k, v in base.state_dict().items():  # same init for the shared network
        assert torch.equal(v, nstate[k]), k
    tb = PPOTrainer(factory(privileged=False), base, cfg, seed=4, total_updates=1)
    tn = NeuroTrainer(factory(), neuro, cfg, seed=4, total_updates=1)
    for tr in (tb, tn):
        tr._begin_chunk(0)
        tr.collect()
    sb, sn = tb.storage, tn.storage
    assert torch.equal(sb.actions, sn.actions)
    assert torch.equal(sb.logprobs, sn.logprobs)
    assert torch.equal(sb.values, sn.values) and torch.equal(sb.dones, sn.dones)
    assert not bool(sn.planned.any())
    # the action distribution itself, on the whole rollout
    with torch.no_grad():
        logits, *_ = base.forward_seq({k: sb.obs[k] for k in base.obs_keys}, sb.h0, sb.masks)
        out = tn.acting.step({k: sn.obs[k][5] for k in sn.obs}, torch.zeros(2, 16),
                             sn.masks[5] * 0, np.zeros(2, dtype=np.int64), tn.calibrator.q)
        ref = base.step({k: sb.obs[k][5] for k in base.obs_keys}, torch.zeros(2, 16),
                        sb.masks[5] * 0)[0]
    assert torch.equal(out["probs"], torch.softmax(ref, -1))
    assert torch.isfinite(logits).all()
    tb.close()
    tn.close()


# ------------------------------------------------------------------ the planning grid
def test_goal_cells_on_hand_checked_poses():
    E = 3  # cells 0 1 2 / 3 4 5 / 6 7 8 (row 0 ahead, agent at 4), outside = 9
    agent = np.array([5, 5])
    cases = [  # (goal, heading, cell): headings 0 east, 1 south, 2 west, 3 north
        ((6, 5), 0, 1), ((5, 6), 0, 5), ((5, 4), 0, 3), ((4, 5), 0, 7), ((5, 5), 0, 4),
        ((5, 6), 1, 1), ((4, 5), 1, 5), ((6, 6), 1, 0), ((4, 5), 2, 1), ((5, 4), 2, 5),
        ((5, 4), 3, 1), ((6, 5), 3, 5), ((4, 4), 3, 0), ((6, 6), 3, 8),
        ((7, 5), 0, 9), ((5, 7), 3, 9), ((5, 3), 0, 9),
    ]
    for goal, d, cell in cases:
        assert int(goal_cells(np.array(goal), agent, np.array(d), E)) == cell, (goal, d)
    # 3x3 env cells per planning cell: the agent's planning cell spans offsets -1..1
    for fwd, cell in ((1, 4), (2, 1), (4, 1), (5, 9), (-1, 4), (-2, 7), (-4, 7), (-5, 9)):
        g = np.array([5 + fwd, 5])
        assert int(goal_cells(g, agent, np.array(0), E, cell=3)) == cell, fwd
    # batched, E = 5 (agent at 12, outside 25)
    # facing south, (7, 5) is 2 cells to the left: (row 2, col 0); (5, 8) is 3 ahead: outside
    out = goal_cells(np.array([[[7, 5], [5, 8]]]), np.array([[[5, 5]]]), np.array([[1]]), 5)
    assert out.tolist() == [[10, 25]]
    with pytest.raises(ValueError, match="cell must be odd"):
        goal_cells(np.array([1, 1]), agent, np.array(0), 3, cell=2)


def test_goal_cells_agree_with_the_env_map_crop():
    """The goal's category pixel in the oraclemap crop (no fog) is in the planning cell
    that :func:`goal_cells` computes, for every heading."""
    env = MultiONEnv(task="smon", m=1, k=2, agent="oraclemap", size=9, n_train_layouts=1,
                     crop_size=7)
    env.reset(seed=0)
    walls = env.layouts[0].walls
    free = [(x, y) for y in range(walls.shape[0]) for x in range(walls.shape[1])
            if not walls[y, x]]
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(30):
        a, g = (free[i] for i in rng.choice(len(free), 2, replace=False))
        d = int(rng.integers(4))
        obs, info = env.reset(seed=1, options={"layout": 0, "agent_pos": a, "agent_dir": d,
                                               "goal_cells": np.array([g]),
                                               "goal_categories": np.array([1])})
        pix = np.argwhere(obs["map"][MAP_OBJECTS + 1] > 0)
        cell = int(goal_cells(np.array(g), np.array(a), np.array(d), E=7))
        if len(pix) == 0:
            assert cell == 49  # outside the crop, outside the grid
            continue
        r, c = pix[0]
        assert cell == r * 7 + c, (a, g, d)
        checked += 1
    assert checked >= 5


def test_blocked_cells_read_the_crop_walls():
    maps = np.zeros((1, 4, 7, 7))
    maps[0, MAP_WALL, 2, 3] = 1.0  # the pixel just ahead of the agent (3, 3)
    maps[0, MAP_WALL, 0, 0] = 1.0  # a corner outside the 3x3 planning grid
    b = blocked_cells(maps, 3)
    assert b.shape == (1, 10) and b[0, 1] == 1.0 and b.sum() == 1.0
    b3 = blocked_cells(maps, 2 + 1, cell=1)
    assert np.array_equal(b, b3)
    coarse = blocked_cells(maps, 1, cell=7)  # one planning cell = the whole crop
    assert coarse[0, 0] == pytest.approx(2 / 49) and coarse[0, 1] == 0.0
    with pytest.raises(ValueError, match="must fit in the map crop"):
        blocked_cells(maps, 5, cell=3)


def test_target_slots_and_config_errors():
    goal = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    assert target_slots(goal, 2).tolist() == [[1, -1], [0, 2], [-1, -1]]
    with pytest.raises(ValueError, match="n_slots"):
        target_slots(goal, 1)
    with pytest.raises(ValueError, match="task_weight"):
        NeuroConfig(task_weight=1.0)
    with pytest.raises(ValueError, match="aggregator"):
        NeuroConfig(aggregator="mean")
    with pytest.raises(ValueError, match="temperature"):
        NeuroConfig(temperature=0.0)
    with pytest.raises(ValueError, match="privileged_info"):
        NeuroTrainer(factory(privileged=False), neuro_policy(NeuroConfig()),
                     PPOConfig(num_envs=2, rollout_len=4, num_minibatches=1), 0, 1)


@pytest.mark.parametrize("task", ["smon", "umon"])
def test_with_the_outside_vertex_in_the_set_only_the_in_grid_game_reaches_the_picnn(task):
    """A set that holds the never-detected outside vertex: nature puts the target there, every
    plan has the same value and the task gradient to the PICNN is zero (DESIGN 4.1's game);
    ``outside_in_game=False`` plays on the grid's cells (m_outside = 0) and the gradient is
    there, with nature's worst case off the outside cell."""
    n_slots = 2 if task == "umon" else 1
    # seed 9: the outside cell has the lowest score (the likeliest cell, as in training, where
    # the true cell is mostly outside a 3 × 3 grid)
    pol, feats, cats, blocked, pi_net, _ = tiny_instance(n_slots, M=1, seed=9)
    with torch.no_grad():
        G = pol.cell_scores(pol.target_features(feats, cats))
    q = float(G[:, -1].max()) + 1e-3  # every target's outside vertex is in its set
    assert q < float(G.max(1).values.min())  # ... and no set is the whole simplex
    assert bool((G.argmin(1) == G.shape[1] - 1).all())
    planned = torch.ones(1, dtype=torch.bool)
    actions = torch.tensor([1])
    norms = {}
    for inside in (True, False):
        pol.neuro = NeuroConfig(picnn_hidden=4, temperature=0.1, outside_in_game=inside)
        planner = make_planner(pol.neuro, pol.picnn, task, smooth=True)
        tp = plan_steps(pol, planner, feats, cats, blocked, pi_net, q)
        assert bool(tp.ok.all())
        obj = mixture_log_prob(pi_net.log(), tp.pi_task, 0.4, planned, actions).sum() \
            + tp.value.sum()
        grads = torch.autograd.grad(obj, list(pol.picnn.parameters()), allow_unused=True)
        norms[inside] = sum(float(g.norm() ** 2) for g in grads if g is not None) ** 0.5
        outside_mass = tp.beliefs[..., -1].nan_to_num()
        if inside:
            assert float(outside_mass.min()) > 0.95  # nature hides every target outside
        else:
            assert float(outside_mass.max()) < 1e-4
    assert norms[True] < 1e-7 and norms[False] > 1e-3, norms


@pytest.mark.parametrize("field", ["task_objective", "grad_clip", "plan_gate", "ablation"])
def test_a_choice_field_outside_its_choices_is_an_error_naming_it(field):
    with pytest.raises(ValueError, match=rf"NeuroConfig\.{field} must be one of \["):
        NeuroConfig(**{field: "no-such-choice"})


def test_outside_in_game_must_be_a_bool_and_is_a_config_key():
    with pytest.raises(ValueError, match="outside_in_game"):
        NeuroConfig(outside_in_game=1)
    from tbro_domains.navigation.domain import NavigationConfig

    cfg = NavigationConfig(agent="neuro", plan_E=5, plan_cell=3, plan_outside=False)
    nc = cfg.neuro()
    assert (nc.E, nc.cell, nc.success_radius, nc.outside_in_game) == (5, 3, 0, False)
    with pytest.raises(ValueError, match="plan_cell"):
        NavigationConfig(agent="neuro", plan_E=5, plan_cell=5)


def test_the_in_grid_gate_plans_only_for_targets_whose_set_excludes_the_outside_cell():
    """U-MON, two targets per step, q between the two targets' outside-cell scores: with
    ``plan_gate="in_grid"`` the target whose set holds the outside vertex leaves the game, and
    the step's plan is the plan for the other target alone (its slot moved first, its belief
    back in its own slot); with q above both the step is not planned (π_task = π_net); the
    default ``"always"`` plans for both."""
    pol, feats, cats, blocked, pi_net, _ = tiny_instance(2, M=1, seed=9)
    with torch.no_grad():
        G = pol.cell_scores(pol.target_features(feats, cats))
    out = G[:, -1]  # (2,): the two targets of the one step
    keep = int(out.argmax())  # the target whose outside score is the larger
    q = float(out.mean())
    assert float(out.min()) < q < float(out.max())
    cfg = dict(picnn_hidden=4, temperature=0.1)
    pol.neuro = NeuroConfig(**cfg, plan_gate="in_grid")
    planner = make_planner(pol.neuro, pol.picnn, "umon", smooth=True)
    with torch.no_grad():
        tp = plan_steps(pol, planner, feats, cats, blocked, pi_net, q)
        pol.neuro = NeuroConfig(**cfg)
        alone = cats.clone()
        alone[0] = torch.tensor([int(cats[0, keep]), -1])
        ref = plan_steps(pol, planner, feats, alone, blocked, pi_net, q)
        both = plan_steps(pol, planner, feats, cats, blocked, pi_net, q)
    assert bool(tp.gated.all()) and bool(tp.ok.all())
    assert torch.allclose(tp.pi_task, ref.pi_task) and torch.allclose(tp.value, ref.value)
    assert torch.allclose(tp.beliefs[0, keep], ref.beliefs[0, 0], equal_nan=True)
    assert bool(torch.isnan(tp.beliefs[0, 1 - keep]).all())
    assert not torch.allclose(both.value, tp.value)  # two targets in the game: another value
    pol.neuro = NeuroConfig(**cfg, plan_gate="in_grid")
    with torch.no_grad():
        none = plan_steps(pol, planner, feats, cats, blocked, pi_net, float(out.max()) + 1e-3)
    assert not bool(none.gated.any()) and not bool(none.ok.any())
    assert torch.equal(none.pi_task, pi_net)
    with pytest.raises(ValueError, match="plan_gate"):
        NeuroConfig(plan_gate="sometimes")
    from tbro_domains.navigation.domain import NavigationConfig

    assert NavigationConfig(agent="neuro", plan_gate="in_grid").neuro().plan_gate == "in_grid"
