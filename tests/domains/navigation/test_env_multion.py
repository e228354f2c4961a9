"""MultiON environment rules, scripted episodes, observation contract, determinism, configs."""

import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import tbro_domains.navigation  # noqa: F401  (registers tbro/MultiON-v0)
from tbro_domains.navigation.env import NO_ACTION, MultiONEnv, save_episode_strip
from tbro_domains.navigation.layouts import layout_from_strings

CORRIDOR = layout_from_strings(["#########", "#.......#", "#########"])
EAST, SOUTH, WEST, NORTH = 0, 1, 2, 3
FOUND, FWD, LEFT, RIGHT = 0, 1, 2, 3


def corridor_env(m=1, task="smon", **kw):
    return MultiONEnv(task=task, m=m, k=4, layouts=[CORRIDOR], crop_size=5, **kw)


def run(env, actions):
    out = []
    for a in actions:
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            break
    return out


def test_perfect_route_success_spl_one_and_rewards():
    env = corridor_env()
    _, info = env.reset(seed=0, options={"goal_cells": [(6, 1)], "agent_pos": (1, 1),
                                         "agent_dir": EAST})
    assert info["privileged"]["distance"] == 5.0
    steps = run(env, [FWD] * 4 + [FOUND])
    rewards = [s[1] for s in steps]
    # MultiON's 0.25 per step of progress (0.25 m steps); the default was 1.0 per cell
    assert rewards[:4] == pytest.approx([-0.01 + 0.25] * 4)
    assert rewards[4] == pytest.approx(-0.01 + 3.0)
    obs, _, terminated, truncated, info = steps[-1]
    assert terminated and not truncated
    assert info["episode_metrics"] == {"success": 1.0, "progress": 1.0, "spl": 1.0, "ppl": 1.0,
                                       "length": 4.0, "goals_found": 1.0, "steps": 5.0}
    assert obs["prev_action"] == FOUND


def test_detour_and_blocked_forward():
    env = corridor_env(success_radius=0)
    env.reset(seed=0, options={"goal_cells": [(6, 1)], "agent_pos": (1, 1), "agent_dir": EAST})
    # 6 forwards to x=7, a blocked forward (no-op), turn around, 1 forward back to x=6.
    steps = run(env, [FWD] * 6 + [FWD, LEFT, LEFT, FWD, FOUND])
    assert steps[6][4]["privileged"]["agent_pos"].tolist() == [7, 1]
    assert steps[6][1] == pytest.approx(-0.01)  # blocked: no move, no shaping
    m = steps[-1][4]["episode_metrics"]
    assert m["success"] == 1.0 and m["length"] == 7.0 and m["steps"] == 11.0
    assert m["spl"] == pytest.approx(5 / 7)


def test_wrong_found_ends_episode_with_progress_and_ppl():
    env = corridor_env(m=2)
    env.reset(seed=0, options={"goal_cells": [(5, 1), (7, 1)], "agent_pos": (3, 1),
                               "agent_dir": WEST})
    # Detour west (L=1), turn round, 2 forwards to x=4 (L=3, 1 cell from goal 0): FOUND ok.
    steps = run(env, [FWD, RIGHT, RIGHT, FWD, FWD, FOUND])
    assert steps[-1][1] == pytest.approx(-0.01 + 3.0)
    assert not steps[-1][2]
    info = steps[-1][4]
    assert info["privileged"]["current_goal"] == 1 and info["privileged"]["distance"] == 3.0
    # Second FOUND 3 cells from goal 1: wrong, episode over.
    _, r, terminated, truncated, info = env.step(FOUND)
    assert terminated and not truncated and r == pytest.approx(-0.01)
    m = info["episode_metrics"]
    assert m["success"] == 0.0 and m["spl"] == 0.0 and m["progress"] == 0.5
    assert m["ppl"] == pytest.approx(0.5 * 2 / 3)
    with pytest.raises(ValueError, match="action"):
        env.step(4)


def test_step_after_the_episode_ended_raises_until_reset():
    env = corridor_env(max_steps=2)
    opts = {"goal_cells": [(6, 1)], "agent_pos": (1, 1), "agent_dir": EAST}
    env.reset(seed=0, options=opts)
    _, _, terminated, _, _ = env.step(FOUND)  # wrong FOUND: terminated
    assert terminated
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(FWD)
    env.reset(seed=0, options=opts)
    assert env.step(FWD)[3] is False and env.step(FWD)[3] is True  # truncated at max_steps
    with pytest.raises(RuntimeError, match=r"call reset\(\)"):
        env.step(FWD)
    env.reset(seed=1, options=opts)
    assert env.step(FWD)[1] == pytest.approx(-0.01 + 0.25)
    wrapped = gym.make("tbro/MultiON-v0", m=1, k=2, layouts=[CORRIDOR], max_steps=1)
    wrapped.reset(seed=0)
    wrapped.step(FWD)
    with pytest.raises(RuntimeError, match="after the episode ended"):
        wrapped.step(FWD)


def test_gym_make_works_in_a_process_that_imports_only_gymnasium(tmp_path):
    # gymnasium 1.x has no plugin entry points: the module-qualified id imports the domain
    code = textwrap.dedent("""
        import sys
        import gymnasium as gym
        assert not any(m.startswith("tbro") for m in sys.modules), "domain imported early"
        env = gym.make("tbro_domains.navigation:tbro/MultiON-v0", m=1, k=2, size=9,
                       n_train_layouts=1, max_steps=3)
        obs, _ = env.reset(seed=0)
        assert env.unwrapped.__class__.__name__ == "MultiONEnv" and obs["rgbd"].ndim == 3
        gym.make("tbro/MultiON-v0", m=1, k=2, size=9, n_train_layouts=1).reset(seed=0)
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_smon_found_near_a_later_goal_is_wrong():
    env = corridor_env(m=2)
    env.reset(seed=0, options={"goal_cells": [(7, 1), (2, 1)], "agent_pos": (3, 1),
                               "agent_dir": WEST})
    _, _, terminated, _, info = env.step(FOUND)
    assert terminated and info["episode_metrics"]["goals_found"] == 0.0


def test_umon_any_order_shortest_route_and_nearest_goal_shaping():
    env = corridor_env(m=2, task="umon")
    obs, info = env.reset(seed=0, options={"goal_cells": [(7, 1), (2, 1)], "agent_pos": (3, 1),
                                           "agent_dir": WEST, "goal_categories": [0, 2]})
    assert obs["goal"].tolist() == [1, 0, 1, 0]  # multi-hot of remaining goals
    assert info["privileged"]["current_goal"] == 1  # the nearest unfound goal
    obs, r, terminated, _, info = env.step(FOUND)
    assert not terminated and r == pytest.approx(-0.01 + 3.0)
    assert obs["goal"].tolist() == [1, 0, 0, 0]
    assert info["privileged"]["current_goal"] == 0 and info["privileged"]["distance"] == 4.0
    steps = run(env, [LEFT, LEFT, FWD, FWD, FWD, FOUND])
    # -0.01 + 0.25 per cell towards the goal (the shaping scale was 1.0 before: 0.99)
    assert [s[1] for s in steps[2:5]] == pytest.approx([0.24] * 3)
    m = steps[-1][4]["episode_metrics"]
    assert m["success"] == 1.0 and m["length"] == 3.0
    rec = env.episode_record()
    assert rec.geodesic_total == 6.0  # shortest order 1 -> 0, not the listed 0 -> 1 (= 9)
    assert m["spl"] == 1.0


def test_radius_metric_geodesic_vs_euclidean_and_truncation():
    lay = layout_from_strings(["#####", "#...#", "#.#.#", "#...#", "#####"])
    opts = {"goal_cells": [(2, 3)], "agent_pos": (2, 1), "agent_dir": EAST}
    # Through the wall at (2, 2): Euclidean distance 2, geodesic 4.
    for metric, success in (("euclidean", 1.0), ("geodesic", 0.0)):
        env = MultiONEnv(m=1, k=2, layouts=[lay], radius_metric=metric, success_radius=2,
                         max_steps=3, crop_size=3, min_start_distance=0)
        env.reset(seed=0, options=opts)
        _, _, terminated, _, info = env.step(FOUND)
        assert terminated and info["episode_metrics"]["success"] == success, metric
    env.reset(seed=0, options=opts)
    steps = run(env, [LEFT, LEFT, LEFT])  # no FOUND: truncated after max_steps = 3
    assert steps[-1][3] and not steps[-1][2]
    assert steps[-1][4]["episode_metrics"]["steps"] == 3.0


def test_distractors_are_non_goal_categories():
    env = MultiONEnv(m=2, k=8, n_distractors=3)
    env.reset(seed=5)
    assert len(env._object_cats) == 5
    assert not set(env._object_cats[2:].tolist()) & set(env._goal_cats.tolist())
    assert len({tuple(c) for c in env._object_cells.tolist()}) == 5


@pytest.mark.parametrize("agent", ["nomap", "oraclemap", "oracleegomap"])
@pytest.mark.parametrize("task", ["smon", "umon"])
def test_observations_match_declared_space(agent, task):
    env = gym.make("tbro/MultiON-v0", task=task, m=3, agent=agent, max_steps=40, crop_size=11)
    space = env.observation_space
    assert ("map" in space.spaces) == (agent != "nomap")
    assert space["rgbd"].shape[0] == 4 and 16 <= space["rgbd"].shape[1] <= 32
    assert 32 <= space["rgbd"].shape[2] <= 64
    if agent != "nomap":
        assert space["map"].shape == (3 + 8, 11, 11)
    obs, info = env.reset(seed=1)
    assert obs["prev_action"] == NO_ACTION
    assert space.contains(obs)
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, _, terminated, truncated, info = env.step(int(rng.integers(1, 4)))
        assert space.contains(obs)
        p = info["privileged"]
        assert p["goal_positions"].shape == (3, 2) and p["goal_positions"].dtype.kind == "i"
        assert 0 <= p["direction"] < 12 and p["seen"] in (0, 1)
        assert 0 <= p["distance_bin"] < 35 and p["distance"] >= 0
        if terminated or truncated:
            assert set(info["episode_metrics"]) == {"success", "progress", "spl", "ppl",
                                                    "length", "goals_found", "steps"}
            obs, info = env.reset()
    goal = obs["goal"]
    assert goal.sum() == (1 if task == "smon" else 3 - info["privileged"]["found"].sum())


def test_same_seed_same_episode_and_different_seed_differs():
    def rollout(seed):
        env = gym.make("tbro/MultiON-v0", agent="oracleegomap", n_distractors=1)
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(123)
        traj = [(obs, info["privileged"]["goal_positions"])]
        for _ in range(40):
            obs, r, te, tr, info = env.step(int(rng.integers(0, 4)) if _ > 30 else
                                            int(rng.integers(1, 4)))
            traj.append((obs, r))
            if te or tr:
                break
        return traj

    a, b, c = rollout(11), rollout(11), rollout(12)
    assert len(a) == len(b)
    for (oa, xa), (ob, xb) in zip(a, b, strict=True):
        for key in oa:
            assert np.array_equal(oa[key], ob[key])
        assert np.array_equal(xa, xb)
    pairs = zip(a, c, strict=False)
    assert any(not np.array_equal(oa["rgbd"], oc["rgbd"]) for (oa, _), (oc, _) in pairs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"m": 3, "k": 2}, "m"),
        ({"m": 4}, "m"),
        ({"m": 0}, "m"),
        ({"crop_size": 14, "agent": "oraclemap"}, "crop_size"),
        ({"task": "xmon"}, "task"),
        ({"agent": "map"}, "agent"),
        ({"split": "dev"}, "split"),
        ({"radius_metric": "manhattan"}, "radius_metric"),
        ({"max_steps": 0}, "max_steps"),
        ({"k": 13}, "k"),
        ({"success_radius": -1}, "success_radius"),
        ({"n_distractors": 1, "m": 2, "k": 2}, "n_distractors"),
    ],
)
def test_invalid_configs_raise_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        MultiONEnv(**kwargs)
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        gym.make("tbro/MultiON-v0", **kwargs)


def test_splits_use_their_own_layouts():
    tr = MultiONEnv(split="train")
    te = MultiONEnv(split="test_family")
    assert len(tr.layouts) == 20
    assert not {x.digest for x in tr.layouts} & {x.digest for x in te.layouts}
    env = MultiONEnv(split="val", n_layouts=3)
    seen = set()
    for s in range(12):
        env.reset(seed=s)
        seen.add(env.layout_index)
    assert seen <= {0, 1, 2} and len(seen) > 1


def test_render_and_episode_strip(tmp_path):
    env = gym.make("tbro/MultiON-v0", render_mode="rgb_array", tile_size=8, agent="oracleegomap")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (17 * 8, 17 * 8, 3) and frame.dtype == np.uint8
    path = save_episode_strip(env, tmp_path / "strip.png", seed=2, max_frames=5)
    from PIL import Image

    img = Image.open(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert img.size[0] >= 5 * 17 * 8  # five panels side by side


def test_vector_env_same_step_autoreset_reports_metrics():
    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.make("tbro/MultiON-v0", agent="oraclemap", max_steps=15)] * 2,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    obs, _ = envs.reset(seed=0)
    assert obs["rgbd"].shape == (2, 4, 24, 32) and obs["map"].shape == (2, 11, 15, 15)
    ended = 0
    for _ in range(16):
        obs, _, te, tr, infos = envs.step(np.array([1, 2]))
        if (te | tr).any():
            ended += int((te | tr).sum())
            assert "episode_metrics" in infos["final_info"]
    assert ended == 2
    envs.close()


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    for agent in ("nomap", "oracleegomap"):
        check_env(gym.make("tbro/MultiON-v0", agent=agent).unwrapped, skip_render_check=True)


def test_invalid_reset_options_raise():
    env = corridor_env(m=2)
    with pytest.raises(ValueError, match="goal_cells"):
        env.reset(seed=0, options={"goal_cells": [(0, 0), (2, 1)]})  # a wall
    with pytest.raises(ValueError, match="goal_cells"):
        env.reset(seed=0, options={"goal_cells": [(2, 1), (2, 1)]})
    with pytest.raises(ValueError, match="agent_pos"):
        env.reset(seed=0, options={"agent_pos": (-1, 1)})
    with pytest.raises(ValueError, match="layout"):
        env.reset(seed=0, options={"layout": 3})
    _, info = env.reset(seed=0, options={"goal_categories": [3, 1]})
    assert info["privileged"]["current_category"] == 3


def oracle_action(env, field):
    """Greedy shortest-path policy on a goal's BFS field: FOUND within R, else step downhill."""
    x, y = env.agent_pos
    if field[y, x] <= env.success_radius:
        return FOUND
    h = env.agent_dir
    for turn, action in ((0, FWD), (1, RIGHT), (3, LEFT), (2, RIGHT)):
        dx, dy = [(1, 0), (0, 1), (-1, 0), (0, -1)][(h + turn) % 4]
        if field[y + dy, x + dx] < field[y, x]:
            return action
    raise AssertionError("no downhill neighbour")


@pytest.mark.parametrize("split", ["train", "val", "test", "test_family"])
@pytest.mark.parametrize("task", ["smon", "umon"])
def test_oracle_policy_succeeds_and_metrics_are_consistent(split, task):
    from tbro_domains.navigation.env import bfs_distance_field

    env = MultiONEnv(task=task, m=3, split=split, n_layouts=5, max_steps=400)
    for seed in range(4):
        _, info = env.reset(seed=seed)
        walls = env.layouts[env.layout_index].walls
        p = info["privileged"]
        goals = p["goal_positions"]
        assert len({tuple(g) for g in goals.tolist()}) == 3
        assert not walls[goals[:, 1], goals[:, 0]].any()
        fields = [bfs_distance_field(walls, tuple(g)) for g in goals.tolist()]
        x, y = env.agent_pos
        assert min(f[y, x] for f in fields) >= env.min_start_distance
        forwards = 0
        while True:
            p = info["privileged"]
            assert p["distance"] == fields[p["current_goal"]][env.agent_pos[1], env.agent_pos[0]]
            a = oracle_action(env, fields[p["current_goal"]])
            before = env.agent_pos
            _, _, terminated, truncated, info = env.step(a)
            forwards += int(env.agent_pos != before)
            if terminated or truncated:
                break
        m = info["episode_metrics"]
        assert m["success"] == 1.0 and not truncated
        assert m["length"] == forwards
        rec = env.episode_record()
        assert m["spl"] == pytest.approx(rec.geodesic_total / max(rec.geodesic_total, forwards))
        assert m["spl"] > 0.7


def test_privileged_info_can_be_left_out_and_is_kept_for_aux_agents():
    from tbro_domains.navigation.train import make_env_factory

    env = corridor_env(privileged_info=False)
    opts = {"goal_cells": [(6, 1)], "agent_pos": (1, 1), "agent_dir": EAST}
    _, info = env.reset(seed=0, options=opts)
    assert "privileged" not in info
    steps = run(env, [FWD] * 4 + [FOUND])
    assert "privileged" not in steps[-1][4] and steps[-1][4]["episode_metrics"]["success"] == 1.0
    # the same episode with the labels: identical observations and rewards
    ref = corridor_env()
    ref.reset(seed=0, options=opts)
    ref_steps = run(ref, [FWD] * 4 + [FOUND])
    assert [s[1] for s in steps] == [s[1] for s in ref_steps]
    with pytest.raises(ValueError, match="privileged_info"):
        corridor_env(privileged_info=1)
    kw = dict(m=1, k=2, split="train", max_steps=10, crop_size=5,
              env_kwargs={"size": 9, "n_train_layouts": 1})
    for agent, has in (("oracleegomap", False), ("oracleegomap_aux", True), ("nomap", False)):
        _, info = make_env_factory(agent, "smon", **kw)().reset(seed=0)
        assert ("privileged" in info) == has, agent
    forced = dict(kw, env_kwargs={**kw["env_kwargs"], "privileged_info": True})
    assert "privileged" in make_env_factory("nomap", "smon", **forced)().reset(seed=0)[1]
