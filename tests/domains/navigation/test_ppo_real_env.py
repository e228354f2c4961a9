"""PPO on the real ``tbro/MultiON-v0`` (tiny houses): autoreset masks, replay, aux labels,
learning above the random policy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tbro_domains.navigation.agents import PolicyConfig, PPOConfig, PPOTrainer, evaluate_policy
from tbro_domains.navigation.train import build_policy, make_env_factory

torch.set_num_threads(1)

SMALL = PolicyConfig(hidden=16, visual_dim=16, map_dim=16, goal_dim=4, action_dim=4)


def trainer(agent: str, task: str, max_steps: int = 12, T: int = 40) -> PPOTrainer:
    make = make_env_factory(
        agent,
        task,
        m=2,
        k=3,
        split="train",
        max_steps=max_steps,
        crop_size=7,
        env_kwargs={"size": 9, "n_train_layouts": 2},
    )
    policy = build_policy(agent, make, SMALL, seed=0)
    cfg = PPOConfig(num_envs=2, rollout_len=T, num_minibatches=1, epochs=1)
    return PPOTrainer(make, policy, cfg, seed=1, total_updates=1)


def test_real_env_rollout_boundaries_replay_and_aux_labels() -> None:
    tr = trainer("oracleegomap_aux", "umon")
    tr._begin_chunk(0)
    episodes = tr.collect()
    st = tr.storage
    n_done = int(st.dones.sum())
    assert n_done >= 2 and len(episodes) == n_done  # 12-step limit inside a 40-step rollout
    assert torch.equal(st.masks[1:], 1.0 - st.dones[:-1])
    new_ep = st.masks == 0
    assert bool((st.obs["prev_action"][new_ep] == 4).all())  # SAME_STEP: a reset observation
    assert bool((st.obs["prev_action"][~new_ep] < 4).all())
    assert bool(st.aux_valid.all())  # the env labels reset and step observations alike
    assert int(st.aux_direction.max()) < 12 and int(st.aux_seen.max()) <= 1
    for ep in episodes:
        assert {"success", "progress", "spl", "ppl", "return"} <= set(ep)
        assert 0.0 <= ep["progress"] <= 1.0 and ep["steps"] <= 12
    with torch.no_grad():
        logits, values, _, _ = tr.policy.forward_seq(st.obs, st.h0, st.masks)
    logp = torch.log_softmax(logits, -1).gather(-1, st.actions[..., None])[..., 0]
    assert torch.allclose(values, st.values, atol=1e-5)
    assert torch.allclose(logp, st.logprobs, atol=1e-5)
    stats = tr.update()
    for key in (
        "policy_loss",
        "value_loss",
        "entropy",
        "aux_seen",
        "aux_direction",
        "aux_distance",
    ):
        assert math.isfinite(stats[key]), key
    assert stats["aux_seen"] > 0
    tr.close()


def test_real_env_training_is_deterministic_per_seed() -> None:
    a, b = trainer("nomap", "smon", T=16), trainer("nomap", "smon", T=16)
    ra, rb = a.train_update(), b.train_update()
    assert ra["policy_loss"] == rb["policy_loss"] and ra["value_loss"] == rb["value_loss"]
    # the episodes still running at the end of training are logged with MultiON's metrics
    assert ra["episodes_cut"] >= 1 and 0.0 <= ra["cut_progress"] <= 1.0
    assert ra["cut_steps"] <= 16
    assert all(
        torch.equal(p, q) for p, q in zip(a.policy.parameters(), b.policy.parameters(), strict=True)
    )
    a.close()
    b.close()


@pytest.mark.slow
def test_short_ppo_run_on_tiny_real_layout_beats_random_policy() -> None:
    # Learning is measured as cells of geodesic progress towards the goal per episode, which
    # does not depend on the reward scale. The shaping scale is 1.0 here, not the default 0.25
    # (MultiON's): at 0.25 the +3 bonus dominates the normalised advantages and 10k frames move
    # the agent only ~0.4 cell (t ~ 2.5 against random); the FOUND bias and the unclipped value
    # loss are the defaults.
    scale, slack, bonus = 1.0, -0.01, 3.0
    make = make_env_factory(
        "oraclemap",
        "smon",
        m=1,
        k=2,
        split="train",
        max_steps=20,
        crop_size=7,
        env_kwargs={"size": 9, "n_train_layouts": 1, "distance_reward_scale": scale},
    )
    small = PolicyConfig(hidden=32, visual_dim=32, map_dim=32, goal_dim=8, action_dim=8)
    policy = build_policy("oraclemap", make, small, seed=0)
    cfg = PPOConfig(num_envs=8, rollout_len=32, num_minibatches=2, lr=5e-3, linear_decay=False)
    tr = PPOTrainer(make, policy, cfg, seed=0, total_updates=40)
    tr.train()
    tr.close()

    def progress(episodes: list[dict[str, float]]) -> np.ndarray:
        """Start minus final geodesic distance (m = 1: a correct FOUND ends the episode)."""
        return np.array(
            [(e["return"] - slack * e["steps"] - bonus * e["goals_found"]) / scale for e in episodes]
        )

    trained = progress(evaluate_policy(policy, make, 128, 8, seed=5))
    with torch.no_grad():  # uniform random policy: zero actor
        policy.actor.weight.zero_()
        policy.actor.bias.zero_()
    rand = progress(evaluate_policy(policy, make, 128, 8, seed=5))
    t_stat = (trained.mean() - rand.mean()) / np.sqrt(
        trained.var() / len(trained) + rand.var() / len(rand)
    )
    assert t_stat > 3.0, (trained.mean(), rand.mean())
    assert trained.mean() > rand.mean() + 0.3
