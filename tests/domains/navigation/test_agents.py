"""Agent networks: inputs per agent, shapes from the observation space, evaluation quotas."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from tbro_domains.navigation.agents import (
    AGENTS,
    NavPolicy,
    PolicyConfig,
    agent_spec,
    evaluate_policy,
    rollout_frames,
)
from tbro_domains.navigation.agents.toy_env import ToyNavEnv

torch.set_num_threads(1)

SMALL = PolicyConfig(hidden=16, visual_dim=16, map_dim=16, goal_dim=4, action_dim=4)


def space(h: int = 12, w: int = 20, k: int = 8, s: int = 9, c: int = 3) -> spaces.Dict:
    return spaces.Dict(
        {
            "rgbd": spaces.Box(0, 1, (4, h, w), np.float32),
            "goal": spaces.Box(0, 1, (k,), np.float32),
            "prev_action": spaces.Discrete(5),
            "map": spaces.Box(0, 1, (c, s, s), np.float32),
        }
    )


def batch(sp: spaces.Dict, n: int) -> dict[str, torch.Tensor]:
    out = {}
    for key, sub in sp.spaces.items():
        arr = np.stack([sub.sample() for _ in range(n)])
        out[key] = torch.as_tensor(arr).long() if key == "prev_action" else torch.as_tensor(arr)
    return out


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_shapes_follow_observation_space(agent: str) -> None:
    for sp in (space(), space(h=32, w=32, k=5, s=15, c=2)):
        pol = NavPolicy(sp, 4, agent, SMALL)
        logits, values, h = pol.step(batch(sp, 3), pol.initial_state(3), torch.ones(3))
        assert logits.shape == (3, 4) and values.shape == (3,) and h.shape == (3, 16)
        assert (pol.map is not None) == agent_spec(agent)[1]
        assert ("map" in pol.obs_keys) == (agent != "nomap")


def test_map_input_matters_only_for_map_agents() -> None:
    sp = space()
    obs = batch(sp, 2)
    other = {k: v.clone() for k, v in obs.items()}
    other["map"] = torch.rand_like(other["map"])
    for agent in ("nomap", "oracleegomap"):
        torch.manual_seed(0)
        pol = NavPolicy(sp, 4, agent, SMALL)
        with torch.no_grad():
            _, v1, _ = pol.step(obs, pol.initial_state(2), torch.ones(2))
            _, v2, _ = pol.step(other, pol.initial_state(2), torch.ones(2))
        assert torch.allclose(v1, v2) == (agent == "nomap")


def test_unknown_agent_and_missing_key_raise() -> None:
    with pytest.raises(ValueError, match="agent"):
        agent_spec("oracle")
    sp = spaces.Dict({k: v for k, v in space().spaces.items() if k != "map"})
    NavPolicy(sp, 4, "nomap", SMALL)
    with pytest.raises(ValueError, match="'map'"):
        NavPolicy(sp, 4, "oraclemap", SMALL)


def test_evaluation_runs_exact_quota_and_is_reproducible() -> None:
    pol = NavPolicy(ToyNavEnv().observation_space, 4, "oraclemap", SMALL)
    eps = evaluate_policy(pol, ToyNavEnv, episodes=10, num_envs=3, seed=4)
    assert len(eps) == 10
    assert [sum(e["env"] == i for e in eps) for i in range(3)] == [4, 3, 3]
    assert all({"success", "progress", "spl", "ppl", "return"} <= set(e) for e in eps)
    again = evaluate_policy(pol, ToyNavEnv, episodes=10, num_envs=3, seed=4)
    assert [e["return"] for e in eps] == [e["return"] for e in again]


def test_rollout_frames_renders_one_episode() -> None:
    env = ToyNavEnv(max_steps=6, render_mode="rgb_array")
    pol = NavPolicy(env.observation_space, 4, "nomap", SMALL)
    frames, metrics = rollout_frames(pol, env, seed=0)
    assert 2 <= len(frames) <= 7 and frames[0].ndim == 3 and frames[0].shape[-1] == 3
    assert metrics["steps"] == len(frames) - 1
