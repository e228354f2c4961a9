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
from tbro_domains.navigation.agents.policy import FOUND_ACTION, obs_to_tensors
from tbro_domains.navigation.agents.toy_env import ToyNavEnv
from tbro_domains.navigation.train import build_policy, make_env_factory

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


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_fresh_policy_rarely_presses_found_on_real_observations(agent: str) -> None:
    # FOUND ends the episode unless a goal is in reach: a uniform initial policy (25 %) wastes
    # the first rollouts; the FOUND bias starts it near e^-3 / (e^-3 + 3) = 1.6 %.
    make = make_env_factory(
        agent, "smon", m=2, k=3, split="train", max_steps=20, crop_size=7,
        env_kwargs={"size": 9, "n_train_layouts": 2},
    )
    pol = build_policy(agent, make, SMALL, seed=0)
    assert float(pol.actor.bias[FOUND_ACTION]) == pytest.approx(-3.0)
    env = make()
    rng = np.random.default_rng(0)
    steps = []  # (T = 6, B = 3): three episodes, the reset observation and five random moves
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        episode = [obs]
        for _ in range(5):
            obs, *_ = env.step(int(rng.integers(1, 4)))
            episode.append(obs)
        steps.append(episode)
    env.close()
    seq = {k: np.stack([[ep[t][k] for ep in steps] for t in range(6)]) for k in pol.obs_keys}
    with torch.no_grad():
        logits, _, _, _ = pol.forward_seq(obs_to_tensors(seq), pol.initial_state(3), torch.ones(6, 3))
    p_found = torch.softmax(logits, -1)[..., FOUND_ACTION]
    assert float(p_found.max()) < 0.1, p_found
    # without the bias the same network is near-uniform over the 4 actions
    no_bias = NavPolicy(env.observation_space, 4, agent, PolicyConfig(
        hidden=16, visual_dim=16, map_dim=16, goal_dim=4, action_dim=4, found_logit_bias=0.0))
    with torch.no_grad():
        logits0, _, _, _ = no_bias.forward_seq(obs_to_tensors(seq), no_bias.initial_state(3),
                                               torch.ones(6, 3))
    assert float(torch.softmax(logits0, -1)[..., FOUND_ACTION].min()) > 0.2


def test_unknown_agent_and_missing_key_raise() -> None:
    with pytest.raises(ValueError, match="agent"):
        agent_spec("oracle")
    sp = spaces.Dict({k: v for k, v in space().spaces.items() if k != "map"})
    NavPolicy(sp, 4, "nomap", SMALL)
    with pytest.raises(ValueError, match="'map'"):
        NavPolicy(sp, 4, "oraclemap", SMALL)
    with pytest.raises(ValueError, match="found_logit_bias"):
        PolicyConfig(found_logit_bias=float("nan"))
    with pytest.raises(ValueError, match="visual_strides"):
        PolicyConfig(visual_strides=())
    with pytest.raises(ValueError, match="map_strides"):
        PolicyConfig(map_strides=(2, 0))


def test_encoder_strides_set_the_conv_stack() -> None:
    # one 3x3 conv per stride; the first baselines' (2, 2, 1) / (1, 2, 2) have three convs
    import dataclasses

    sp = space()
    fast = NavPolicy(sp, 4, "oracleegomap", SMALL)
    old = NavPolicy(sp, 4, "oracleegomap", dataclasses.replace(
        SMALL, visual_strides=(2, 2, 1), map_strides=[1, 2, 2]))
    def convs(m: torch.nn.Module) -> list[tuple[int, ...]]:
        return [c.stride for c in m.modules() if isinstance(c, torch.nn.Conv2d)]

    assert convs(fast.visual) == [(2, 2), (2, 2)] and convs(fast.map) == [(2, 2), (2, 2)]
    assert convs(old.visual) == [(2, 2), (2, 2), (1, 1)]
    assert convs(old.map) == [(1, 1), (2, 2), (2, 2)]
    assert old.cfg.map_strides == (1, 2, 2)  # a list is stored as a tuple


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
