"""Where NeuRO's training time goes: cProfile of a few default updates (the README's speed notes).

Trains the default NeuRO agent (``PolicyConfig()``, ``PPOConfig()`` 16 envs × 64 steps,
``NeuroConfig()``) on 11×11 houses, m = 2, for ``--updates`` updates under cProfile, 1 thread, and
prints the frames/s of each update and the functions with the largest cumulative time. Not a
side-by-side benchmark (nothing is compared in the same run); for orientation only. Usage::

    OMP_NUM_THREADS=1 python benchmarks/neuro_profile.py [--task smon] [--updates 2]
    OMP_NUM_THREADS=1 python benchmarks/neuro_profile.py --arm neuro_realized --plan-every 4

``--arm`` takes the NeuRO arms of ``neuro_pilot.py`` (their ``NeuroConfig`` overrides).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from tbro_domains.navigation.agents import PolicyConfig, PPOConfig  # noqa: E402
from tbro_domains.navigation.agents.neuro import NeuroConfig, NeuroPolicy  # noqa: E402
from tbro_domains.navigation.agents.neuro_trainer import NeuroTrainer  # noqa: E402
from tbro_domains.navigation.train import make_env_factory  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from neuro_pilot import ARMS  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="smon", choices=("smon", "umon"))
    p.add_argument("--updates", type=int, default=2)
    p.add_argument("--top", type=int, default=30)
    p.add_argument("--arm", default="neuro",
                   choices=[k for k, (_, o) in ARMS.items() if o is not None])
    p.add_argument("--plan-every", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    make = make_env_factory("oracleegomap", a.task, m=2, k=8, split="train", max_steps=200,
                            crop_size=15, env_kwargs={"size": 11, "n_train_layouts": 20,
                                                      "layout_family": "house",
                                                      "privileged_info": True})
    env = make()
    torch.manual_seed(0)
    cfg = NeuroConfig(plan_every=a.plan_every, **ARMS[a.arm][1])
    pol = NeuroPolicy(env.observation_space, 4, PolicyConfig(), cfg)
    tr = NeuroTrainer(make, pol, PPOConfig(), seed=0, total_updates=a.updates)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    rows = tr.train()
    prof.disable()
    tr.close()
    print(f"wall {time.perf_counter() - t0:.1f} s for {a.updates} updates")
    for r in rows:
        print({k: r[k] for k in ("update", "fps", "sets_informative", "calib_q") if k in r})
    pstats.Stats(prof).sort_stats("cumtime").print_stats(a.top)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
