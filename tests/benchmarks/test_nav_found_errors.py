"""benchmarks/nav_found_errors.py: the classification of a FOUND press from its pre-action
labels, the shares table, and the loop: it runs evaluate_policy's episodes (same Success per
episode) and every episode gets exactly one ending."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import nav_found_errors as nfe  # noqa: E402

from tbro_domains.navigation.agents import PolicyConfig  # noqa: E402
from tbro_domains.navigation.agents.ppo import evaluate_policy  # noqa: E402
from tbro_domains.navigation.train import build_policy, make_env_factory  # noqa: E402


def _priv(distance: float, pos: tuple[int, int], found: list[bool], seen: int) -> dict:
    goals = np.array([[[2, 2], [6, 5]]])  # one env, goals at (2, 2) and (6, 5)
    return {"distance": np.array([distance]), "agent_pos": np.array([pos]),
            "found": np.array([found]), "goal_positions": goals, "seen": np.array([seen])}


@pytest.mark.parametrize(("priv", "kind"), [
    (_priv(1.0, (6, 4), [True, False], 1), None),                   # current goal in reach
    (_priv(5.0, (3, 3), [True, False], 1), "at a found goal"),      # diagonal to goal 1, found
    (_priv(5.0, (3, 3), [False, False], 1), "goal seen"),           # goal 1 not found yet
    (_priv(5.0, (4, 4), [True, False], 0), "goal unseen"),          # two cells from goal 1
])
def test_a_found_press_is_classified_by_its_pre_action_labels(priv, kind):
    assert nfe.classify_found(priv, 0, radius=1.0) == kind


def test_the_table_shares_of_every_ending_sum_to_one_per_agent():
    eps = pd.DataFrame([
        {"split": "test", "agent": "a", "seed": 0, "goal": 2, "ending": "success"},
        {"split": "test", "agent": "a", "seed": 0, "goal": 2, "ending": "at a found goal"},
        {"split": "test", "agent": "a", "seed": 1, "goal": 1, "ending": "goal unseen"},
        {"split": "test", "agent": "a", "seed": 1, "goal": 1, "ending": "step limit"},
    ])
    (row,) = nfe.table(eps, m=2).to_dict("records")
    assert row["seeds"] == "0,1" and row["episodes"] == 4
    assert row["success"] == 0.25 and row["step_limit"] == 0.25
    assert row["reached_goal2"] == 0.5
    assert row["goal2: at a found goal"] == 0.25 and row["goal1: goal unseen"] == 0.25
    shares = [row["success"], row["step_limit"]] + [row[f"goal{g}: {k}"] for g in (1, 2)
                                                    for k in nfe.KINDS]
    assert sum(shares) == pytest.approx(1.0)


def test_the_loop_runs_evaluate_policys_episodes_and_ends_each_once():
    make = make_env_factory("oracleegomap", "smon", m=2, k=3, split="test", max_steps=12,
                            crop_size=7, env_kwargs={"size": 9, "n_train_layouts": 2,
                                                     "privileged_info": True})
    policy = build_policy("oracleegomap", make, PolicyConfig(hidden=16), seed=0)
    ref = evaluate_policy(policy, make, episodes=12, num_envs=4, seed=7)
    got = nfe.episode_endings(policy, make, episodes=12, seed=7, radius=1.0, num_envs=4)
    assert [(e["env"], e["episode"]) for e in got] == [(e["env"], e["episode"]) for e in ref]
    for k in ("success", "steps", "goals_found"):
        assert [float(e[k]) for e in got] == [float(e[k]) for e in ref], k
    assert len({e["steps"] for e in got}) > 1  # the episodes differ: the match is informative
    # the goal looked for at the end follows the goals found (every goal found: success)
    assert all(e["goal"] == min(e["goals_found"] + 1, 2) for e in got)
    endings = {e["ending"] for e in got}
    assert endings <= {"success", "step limit", *nfe.KINDS}
    assert len(endings) > 1  # an untrained policy ends its episodes in more than one way
