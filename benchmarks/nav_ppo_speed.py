"""PPO + GRU training throughput (frames/s) for each MultiON agent on this machine (1 thread).

For every agent: one warm-up update, then ``--updates`` timed PPO updates (rollout collection
on ``tbro/MultiON-v0`` + the PPO epochs). Prints a table and writes
``benchmarks/results/nav_ppo_speed.{json,md}``. The 1-minute load average is recorded because
the machine is shared: with a load above the core count the wall-clock numbers are lower bounds,
and frames per CPU-second (process time, 1 thread) is the figure that transfers to an idle core.

    python benchmarks/nav_ppo_speed.py [--updates 3] [--hidden 128]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import torch

from tbro_domains.navigation.agents import AGENTS, PolicyConfig, PPOConfig, PPOTrainer
from tbro_domains.navigation.train import build_policy, make_env_factory

RESULTS = Path(__file__).resolve().parent / "results"


def measure(agent: str, args: argparse.Namespace) -> dict[str, float | str | int]:
    make = make_env_factory(agent, args.task, m=2, k=8, split="train", max_steps=250, crop_size=15)
    policy = build_policy(agent, make, PolicyConfig(hidden=args.hidden), seed=0)
    ppo = PPOConfig(num_envs=args.num_envs, rollout_len=args.rollout_len)
    tr = PPOTrainer(make, policy, ppo, seed=0, total_updates=args.updates + 1)
    try:
        tr.train_update()  # warm-up
        t_collect = t_update = 0.0
        cpu0 = time.process_time()
        for _ in range(args.updates):
            t0 = time.perf_counter()
            tr.collect()
            t1 = time.perf_counter()
            tr.update()
            t2 = time.perf_counter()
            tr.update_idx += 1
            t_collect += t1 - t0
            t_update += t2 - t1
        cpu = time.process_time() - cpu0
    finally:
        tr.close()
    frames = args.updates * ppo.frames_per_update
    return {
        "agent": agent,
        "params": sum(p.numel() for p in policy.parameters()),
        "frames_per_s": round(frames / (t_collect + t_update), 1),
        "frames_per_cpu_s": round(frames / cpu, 1),
        "collect_frames_per_s": round(frames / t_collect, 1),
        "update_s_per_rollout": round(t_update / args.updates, 3),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--agents", default=",".join(AGENTS))
    p.add_argument("--task", default="smon")
    p.add_argument("--updates", type=int, default=3)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--rollout-len", type=int, default=128)
    p.add_argument("--out", type=Path, default=RESULTS / "nav_ppo_speed.json")
    args = p.parse_args()
    torch.set_num_threads(1)
    from tbro.io import atomic_write_json, atomic_write_text

    rows = [measure(a, args) for a in args.agents.split(",")]
    setup = (
        f"{args.num_envs} envs x {args.rollout_len} steps, 4 epochs x 2 minibatches, GRU "
        f"{args.hidden}, S-MON m=2 k=8, torch {torch.__version__}, 1 thread, "
        f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}"
    )
    lines = [
        "| agent | params | frames/s (wall) | frames / CPU-s | collect frames/s (wall) | "
        "update s / rollout | load avg |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['agent']} | {r['params']:,} | {r['frames_per_s']} | {r['frames_per_cpu_s']} | "
            f"{r['collect_frames_per_s']} | {r['update_s_per_rollout']} | "
            f"{r['load_avg_1min']} |"
        )
    md = "\n".join(lines) + f"\n\n{setup}\n"
    print(md)
    atomic_write_json(args.out, {"setup": setup, "updates_timed": args.updates, "rows": rows})
    atomic_write_text(args.out.with_suffix(".md"), md)


if __name__ == "__main__":
    main()
