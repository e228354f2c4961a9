"""PPO + GRU training throughput (frames/s) before and after the speed-up, side by side.

For every agent, every setup of ``SETUPS`` gets its own trainer (same seed, same envs); after one
warm-up update each, the timed PPO updates (rollout collection on ``tbro/MultiON-v0`` + the PPO
epochs) are *interleaved* round-robin across the setups, so a load change on the shared machine
hits all of them alike, and each setup's ratio to ``before`` is measured in the same run.

- ``before``: the first baselines' setup: 8 envs x 128 steps, 4 epochs x 2 minibatches,
  encoders with strides (2, 2, 1) / (1, 2, 2) in NCHW, autograd through ``nn.GRU``, envs with
  ``privileged`` infos, 1 thread;
- ``+env``: envs without ``privileged`` infos for the agents that never read them (all but
  +aux; the vector env no longer copies observations in every setup);
- ``+gru``: the update's GRU through ``agents.gru.masked_gru`` (the same function as
  ``nn.GRU`` with a TorchScript backward, about half its time);
- ``+encoders``: strides (2, 2) for both encoders (about half the conv FLOPs per frame) and
  channels-last conv weights;
- ``+epochs``: and MultiON's 2 epochs x 4 minibatches (same 8 gradient steps, half the passes);
- ``after``: and 16 envs x 64 steps (twice the batch per policy step while collecting) = the
  defaults of ``PPOConfig`` / ``PolicyConfig``, 1 thread;
- ``after+2threads``: the same with ``update_threads=2`` (only useful on an idle machine);
- ``after_oldenc``: ``after`` with the encoder strides of ``before`` (not in the default run's
  chain: ``--setups before,after,after_oldenc``).

The 1-minute load average is recorded (the machine is shared: with a load above the core count
the absolute numbers are lower bounds; the ratios are what this benchmark is for). Whether the
faster setup learns as much per frame is ``benchmarks/nav_ppo_learning.py``.

    python benchmarks/nav_ppo_speed.py [--updates 4] [--agents oracleegomap]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path
from typing import Any

import torch

from tbro_domains.navigation.agents import AGENTS, PolicyConfig, PPOConfig, PPOTrainer
from tbro_domains.navigation.train import build_policy, make_env_factory

RESULTS = Path(__file__).resolve().parent / "results"

OLD_PPO = {"num_envs": 8, "rollout_len": 128, "epochs": 4, "num_minibatches": 2}
OLD_ENC = {"visual_strides": (2, 2, 1), "map_strides": (1, 2, 2), "channels_last": False,
           "scripted_gru": False}
#: setup -> (PPOConfig overrides, PolicyConfig overrides, env overrides)
SETUPS: dict[str, tuple[dict[str, Any], dict[str, Any], dict[str, Any]]] = {
    "before": (OLD_PPO, OLD_ENC, {"privileged_info": True}),
    "+env": (OLD_PPO, OLD_ENC, {}),
    "+gru": (OLD_PPO, {**OLD_ENC, "scripted_gru": True}, {}),
    "+encoders": (OLD_PPO, {}, {}),
    "+epochs": ({"num_envs": 8, "rollout_len": 128}, {}, {}),
    "after": ({}, {}, {}),
    "after+2threads": ({"update_threads": 2}, {}, {}),
    # the after setup with the before setup's encoder strides: what equal learning per frame
    # costs (benchmarks/nav_ppo_learning.py: the strides are what the learning lost)
    "after_oldenc": ({}, {"visual_strides": (2, 2, 1), "map_strides": (1, 2, 2)}, {}),
}


class Timed:
    """One setup's trainer and its accumulated timings."""

    def __init__(self, agent: str, setup: str, args: argparse.Namespace) -> None:
        ppo_kw, pol_kw, env_kw = SETUPS[setup]
        make = make_env_factory(agent, args.task, m=2, k=8, split="train", max_steps=250,
                                crop_size=15, env_kwargs=env_kw)
        self.policy = build_policy(agent, make, PolicyConfig(hidden=args.hidden, **pol_kw), 0,
                                   args.device)
        self.ppo = PPOConfig(**ppo_kw)
        self.tr = PPOTrainer(make, self.policy, self.ppo, seed=0,
                             total_updates=args.updates + 1)
        self.tr.train_update()  # warm-up (and the first chunk's env reset)
        self.collect = self.update = self.cpu = 0.0
        self.frames = 0

    def step(self) -> None:
        cpu0, t0 = time.process_time(), time.perf_counter()
        self.tr.collect()
        t1 = time.perf_counter()
        self.tr.update()
        t2 = time.perf_counter()
        self.tr.update_idx += 1
        self.collect += t1 - t0
        self.update += t2 - t1
        self.cpu += time.process_time() - cpu0
        self.frames += self.ppo.frames_per_update


def measure(agent: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    names = [s for s in SETUPS if s in args.setups.split(",")]
    runs = {s: Timed(agent, s, args) for s in names}
    try:
        for _ in range(args.updates):
            for s in names:
                runs[s].step()
    finally:
        for r in runs.values():
            r.tr.close()
    base = runs[names[0]]
    base_fps = base.frames / (base.collect + base.update)
    out = []
    for s, r in runs.items():
        fps = r.frames / (r.collect + r.update)
        out.append({
            "agent": agent,
            "setup": s,
            "params": sum(p.numel() for p in r.policy.parameters()),
            "frames_per_s": round(fps, 1),
            f"ratio_to_{names[0]}": round(fps / base_fps, 2),
            "frames_per_cpu_s": round(r.frames / r.cpu, 1),
            "collect_s_per_1k_frames": round(r.collect / r.frames * 1024, 3),
            "update_s_per_1k_frames": round(r.update / r.frames * 1024, 3),
        })
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--agents", default=",".join(AGENTS))
    p.add_argument("--setups", default=",".join(SETUPS))
    p.add_argument("--task", default="smon")
    p.add_argument("--updates", type=int, default=4, help="timed updates per setup")
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--device", default="cpu", help="policy device: cpu, cuda, cuda:N or auto")
    p.add_argument("--out", type=Path, default=RESULTS / "nav_ppo_speed.json")
    args = p.parse_args()
    torch.set_num_threads(1)
    from tbro.io import atomic_write_json, atomic_write_text
    from tbro.provenance import provenance

    load0 = os.getloadavg()[0]
    rows = [r for a in args.agents.split(",") for r in measure(a, args)]
    load1 = os.getloadavg()[0]
    ratio = next(k for k in rows[0] if k.startswith("ratio_to_"))
    setup = (
        f"S-MON m=2 k=8, 17x17 houses, GRU {args.hidden}, {args.updates} timed updates per "
        f"setup (interleaved), torch {torch.__version__}, collection on 1 thread, "
        f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}, 1-min load "
        f"average {load0:.2f} at the start, {load1:.2f} at the end"
    )
    lines = [
        f"| agent | setup | params | frames/s (wall) | {ratio.replace('_', ' ')} | "
        "frames / CPU-s | collect s / 1k frames | update s / 1k frames |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['agent']} | {r['setup']} | {r['params']:,} | {r['frames_per_s']} | "
            f"{r[ratio]} | {r['frames_per_cpu_s']} | {r['collect_s_per_1k_frames']} | "
            f"{r['update_s_per_1k_frames']} |"
        )
    prov = provenance({"agents": args.agents, "setups": args.setups, "updates": args.updates})
    md = "\n".join(lines) + f"\n\n{setup}\n\ncommit {prov['commit']}, code_hash {prov['code_hash']}\n"
    print(md)
    atomic_write_json(args.out, {"setup": setup, "updates_timed": args.updates, "rows": rows,
                                 **prov})
    atomic_write_text(args.out.with_suffix(".md"), md)


if __name__ == "__main__":
    main()
