"""benchmarks/nav_paired.py: its premise (an env's j-th episode after a seeded reset does not
depend on the actions taken, so two agents see the same evaluation episodes) and its pairing
and interval arithmetic."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import nav_paired  # noqa: E402

from tbro_domains.navigation.train import make_env_factory  # noqa: E402


def _episode_starts(actions_seed: int, task: str, n_episodes: int = 4) -> list[tuple]:
    make = make_env_factory("oracleegomap", task, m=2, k=3, split="test", max_steps=15,
                            crop_size=7, env_kwargs={"size": 9, "n_train_layouts": 2,
                                                     "privileged_info": True})
    env = make()
    rng = np.random.default_rng(actions_seed)
    starts = []
    _, info = env.reset(seed=1234)
    for _ in range(n_episodes):
        p = info["privileged"]
        starts.append((np.asarray(p["goal_positions"]).tolist(),
                       np.asarray(p["agent_pos"]).tolist(), int(p["agent_dir"]),
                       np.asarray(env.unwrapped.grid.encode()).tobytes()))
        done = False
        while not done:
            _, _, term, trunc, info = env.step(int(rng.integers(0, env.action_space.n)))
            done = term or trunc
        _, info = env.reset()  # what the vector env's autoreset does: no seed
    env.close()
    return starts


@pytest.mark.parametrize("task", ["smon", "umon"])
def test_the_episodes_after_a_seeded_reset_do_not_depend_on_the_actions(task):
    a, b = _episode_starts(0, task), _episode_starts(1, task)
    assert a == b
    assert len({s[3] for s in a} | {str(s[0]) for s in a}) > 1  # the episodes differ


def test_pairing_matches_env_and_episode_and_refuses_other_keys():
    a = [{"split": "test", "env": 0, "episode": 0, "success": 1.0, "spl": 0.5, "progress": 1.0},
         {"split": "test", "env": 1, "episode": 0, "success": 0.0, "spl": 0.0, "progress": 0.5}]
    b = [{"split": "test", "env": 1, "episode": 0, "success": 1.0, "spl": 0.8, "progress": 1.0},
         {"split": "test", "env": 0, "episode": 0, "success": 1.0, "spl": 0.25, "progress": 1.0}]
    d = nav_paired.pair(a, b, "test")
    assert d["success"].tolist() == [0.0, 1.0]
    assert d["spl"].tolist() == [-0.25, 0.8]
    with pytest.raises(RuntimeError, match="episode keys"):
        nav_paired.pair(a, b[:1], "test")


def test_intervals_of_a_constant_difference_are_that_constant_and_t_needs_two_seeds():
    lo, hi = nav_paired.bootstrap_ci([np.full(10, 0.2), np.full(30, 0.2)])
    assert lo == pytest.approx(0.2) and hi == pytest.approx(0.2)
    lo, hi = nav_paired.bootstrap_ci([np.array([0.0, 1.0] * 50)])
    assert lo < 0.5 < hi
    assert all(np.isnan(nav_paired.t_interval(np.array([0.1]))))
    lo, hi = nav_paired.t_interval(np.array([0.1, 0.2, 0.3]))
    assert lo < 0.2 < hi


@pytest.mark.parametrize(("milestone", "stem"), [
    (2_000_000, "nav_paired_oraclemap_vs_oracleegomap_smon"),
    (4_000_000, "nav_paired_oraclemap_vs_oracleegomap_smon_4m"),
    (500_000, "nav_paired_oraclemap_vs_oracleegomap_smon_500k"),
    (1_234_567, "nav_paired_oraclemap_vs_oracleegomap_smon_1234567")])
def test_default_out_names_the_milestone_beside_the_2m_table(milestone, stem):
    out = nav_paired.default_out("oracleegomap", "oraclemap", "smon", milestone)
    assert out.name == stem and out.parent == nav_paired.RESULTS
