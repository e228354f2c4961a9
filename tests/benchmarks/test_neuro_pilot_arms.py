"""benchmarks/neuro_pilot.py's arms: every override names an arm, and an arm's env overrides
reach the env (a wrong FOUND costs what the arm says)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from neuro_pilot import ARMS, ENV_OVERRIDES, PPO_OVERRIDES  # noqa: E402

from tbro_domains.navigation.train import make_env_factory  # noqa: E402


def test_every_override_names_an_arm():
    assert set(ENV_OVERRIDES) <= set(ARMS) and set(PPO_OVERRIDES) <= set(ARMS)


@pytest.mark.parametrize("arm", sorted(ENV_OVERRIDES))
def test_an_arms_env_overrides_reach_the_env(arm):
    agent, _ = ARMS[arm]
    make = make_env_factory(agent, "smon", m=2, k=3, split="train", max_steps=10, crop_size=7,
                            env_kwargs={"size": 9, "n_train_layouts": 2, **ENV_OVERRIDES[arm]})
    env = make()
    env.reset(seed=0)
    for key, value in ENV_OVERRIDES[arm].items():
        assert getattr(env.unwrapped, key) == value
    if "wrong_found_penalty" in ENV_OVERRIDES[arm]:
        # FOUND at the start is wrong (goals start beyond the success radius): the slack reward
        # minus the penalty (a step in place: no distance shaping)
        _, reward, terminated, _, _ = env.step(0)
        want = env.unwrapped.slack_reward - ENV_OVERRIDES[arm]["wrong_found_penalty"]
        assert terminated and reward == pytest.approx(want)
    env.close()
