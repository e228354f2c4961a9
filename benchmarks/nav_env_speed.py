"""Environment throughput: tbro/MultiON-v0 (single, Sync/Async vectorised) vs plain minigrid.

Random actions, episodes auto-reset (resets are included in the timing). Prints a table and writes
``benchmarks/results/nav_env_speed.json``. Usage::

    python benchmarks/nav_env_speed.py [--seconds 3] [--num-envs 8] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402
import minigrid  # noqa: E402
import numpy as np  # noqa: E402
from minigrid.wrappers import ImgObsWrapper  # noqa: E402

import tbro_domains.navigation  # noqa: E402, F401  (registers tbro/MultiON-v0)

ENV_ID = "tbro/MultiON-v0"
RESULTS = Path(__file__).resolve().parent / "results" / "nav_env_speed.json"


def time_single(make: Callable[[], gym.Env], seconds: float, seed: int = 0,
                low: int = 0) -> dict[str, Any]:
    """Steps/s of one env with uniform random actions in [low, n); resets count against the
    clock."""
    env = make()
    rng = np.random.default_rng(seed)
    n_actions = int(env.action_space.n)
    env.reset(seed=seed)
    for a in rng.integers(low, n_actions, size=2000):  # warm-up (layout caches, first resets)
        _, _, te, tr, _ = env.step(int(a))
        if te or tr:
            env.reset()
    steps = episodes = 0
    actions = rng.integers(low, n_actions, size=1_000_000)
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(500):
            _, _, te, tr, _ = env.step(int(actions[steps % len(actions)]))
            steps += 1
            if te or tr:
                episodes += 1
                env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return {"steps": steps, "episodes": episodes, "seconds": elapsed,
            "steps_per_s": steps / elapsed, "num_envs": 1}


def time_vector(kind: str, make: Callable[[], gym.Env], num_envs: int, seconds: float,
                seed: int = 0, low: int = 0) -> dict[str, Any]:
    """Env-steps/s (summed over envs) of a Sync/Async vector env, SAME_STEP autoreset."""
    cls = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    envs = cls([make] * num_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    n_actions = int(envs.single_action_space.n)
    for _ in range(200):
        envs.step(rng.integers(low, n_actions, size=num_envs))
    batches = episodes = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(50):
            _, _, te, tr, _ = envs.step(rng.integers(low, n_actions, size=num_envs))
            episodes += int(np.sum(te | tr))
            batches += 1
    elapsed = time.perf_counter() - start
    envs.close()
    steps = batches * num_envs
    return {"steps": steps, "episodes": episodes, "seconds": elapsed,
            "steps_per_s": steps / elapsed, "num_envs": num_envs}


def ours(agent: str, **kw: Any) -> Callable[[], gym.Env]:
    def make() -> gym.Env:
        return gym.make(ENV_ID, agent=agent, **kw)

    return make


def plain(env_id: str, image_only: bool = False) -> Callable[[], gym.Env]:
    """A stock minigrid env; ``image_only`` drops the text mission (vector envs cannot batch
    minigrid's MissionSpace in shared memory)."""

    def make() -> gym.Env:
        env = gym.make(env_id)
        return ImgObsWrapper(env) if image_only else env

    return make


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="timing window per row")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--skip-async", action="store_true")
    parser.add_argument("--strip", type=Path, default=RESULTS.with_suffix(".png"),
                        help="also write a PNG strip of one benchmarked episode (\"\" to skip)")
    args = parser.parse_args(argv)

    rows: list[dict[str, Any]] = []

    obs_desc = {
        "nomap": "rgbd 4x24x32, goal 8, prev_action",
        "oraclemap": "rgbd 4x24x32, goal 8, prev_action, map 11x15x15",
        "oracleegomap": "rgbd 4x24x32, goal 8, prev_action, fog-of-war map 11x15x15",
        "plain": "minigrid default obs: symbolic image 7x7x3, direction, mission",
        "plain_image": "minigrid symbolic image 7x7x3 (ImgObsWrapper)",
    }

    def add(name: str, actions: str, mode: str, result: dict[str, Any], obs: str) -> None:
        row = {"env": name, "actions": actions, "mode": mode, "obs": obs, **result}
        row["mean_episode_length"] = result["steps"] / max(1, result["episodes"])
        rows.append(row)
        print(f"{name:<40} {actions:<8} {mode:<6} {row['num_envs']:>4} "
              f"{row['steps_per_s']:>9,.0f} {row['mean_episode_length']:>7.1f}", flush=True)

    print(f"{'env':<40} {'actions':<8} {'mode':<6} {'envs':>4} {'steps/s':>9} {'ep.len':>7}")
    print("-" * 80)
    cfg = {"task": "smon", "m": 2, "k": 8, "max_steps": 500}
    # "moves": random forward / turns only (long episodes, step cost); "all": uniform over the
    # 4 actions, so FOUND (usually wrong) ends most episodes in a few steps (reset cost).
    for agent in ("nomap", "oraclemap", "oracleegomap"):
        for actions, low in (("moves", 1), ("all", 0)):
            add(f"{ENV_ID} {agent}", actions, "single",
                time_single(ours(agent, **cfg), args.seconds, low=low), obs_desc[agent])
    add(f"{ENV_ID} oracleegomap umon m=3", "moves", "single",
        time_single(ours("oracleegomap", task="umon", m=3, k=8), args.seconds, low=1),
        obs_desc["oracleegomap"])
    kinds = ("sync",) if args.skip_async else ("sync", "async")
    for kind in kinds:
        add(f"{ENV_ID} oracleegomap", "moves", kind,
            time_vector(kind, ours("oracleegomap", **cfg), args.num_envs, args.seconds, low=1),
            obs_desc["oracleegomap"])
    for env_id in ("MiniGrid-MultiRoom-N4-S5-v0", "MiniGrid-Empty-16x16-v0"):
        add(env_id, "all", "single", time_single(plain(env_id), args.seconds), obs_desc["plain"])
    for kind in kinds:
        add("MiniGrid-MultiRoom-N4-S5-v0", "all", kind,
            time_vector(kind, plain("MiniGrid-MultiRoom-N4-S5-v0", image_only=True),
                        args.num_envs, args.seconds), obs_desc["plain_image"])

    result = {
        "benchmark": "nav_env_speed",
        "description": "environment steps/s with uniform random actions (moves: forward/turns "
                       "only; all: every action incl. FOUND, reset-heavy), resets included; "
                       "vector rows count env-steps summed over envs (SAME_STEP autoreset)",
        "command": "python benchmarks/nav_env_speed.py " + " ".join(argv or sys.argv[1:]),
        "seconds_per_row": args.seconds,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "load_average_at_end": os.getloadavg() if hasattr(os, "getloadavg") else None,
        },
        "versions": {"numpy": np.__version__, "gymnasium": gym.__version__,
                     "minigrid": minigrid.__version__},
        "rows": rows,
    }
    if str(args.strip):
        from tbro_domains.navigation.env import save_episode_strip

        env = gym.make(ENV_ID, agent="oracleegomap", m=3, n_distractors=2)
        save_episode_strip(env, args.strip, seed=8, max_frames=8, every=4, tile_size=10)
        result["episode_strip"] = str(args.strip)
        print(f"wrote {args.strip}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(args.out)
    print(f"\nwrote {args.out}")
    return result


if __name__ == "__main__":
    main()
