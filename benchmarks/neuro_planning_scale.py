"""NeuRO's acting cost per planning scale (E, τ) — the inference-time column of the paper's Table 2.

For each task and planning scale ``(E, τ) ∈ {(3, 4), (3, 6), (5, 4), (5, 6)}`` (the E × E
planning grid of single env cells, paths of τ moves), an untrained NeuRO agent
(``neuro_realized``'s config, the planner on every step) on the baselines' setting (17×17
houses, m = 2 of k = 8, 16 envs) collects one rollout to calibrate ``q`` from its own pairs,
then one timed rollout of 64 steps: milliseconds per env step with the planner, next to the
same agent with ``λ_b = 0`` (no planner: exactly the OracleEgoMap baseline's actions) timed in
the same run, their ratio, the path library's size K and the fraction of planned steps whose
sets were informative. Success at each scale needs training at each scale (not done here).
Single thread; the machine's other load is stated by the caller. Usage::

    OMP_NUM_THREADS=1 python benchmarks/neuro_planning_scale.py [--tasks smon,umon] [--reps 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from tbro.io import atomic_write_text  # noqa: E402
from tbro.provenance import provenance  # noqa: E402
from tbro_domains.navigation.agents import PolicyConfig, PPOConfig  # noqa: E402
from tbro_domains.navigation.agents.neuro import NeuroConfig, NeuroPolicy  # noqa: E402
from tbro_domains.navigation.agents.neuro_trainer import NeuroTrainer  # noqa: E402
from tbro_domains.navigation.train import make_env_factory  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from neuro_pilot import ARMS  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
SCALES = ((3, 4), (3, 6), (5, 4), (5, 6))


def timed_rollout(task: str, E: int, tau: int, task_weight: float, seed: int
                  ) -> tuple[float, dict[str, float], int]:
    """(ms per env step of one calibrated rollout, its collect stats, K)."""
    make = make_env_factory("oracleegomap", task, m=2, k=8, split="train", max_steps=500,
                            crop_size=15, env_kwargs={"size": 17, "n_train_layouts": 20,
                                                      "layout_family": "house",
                                                      "privileged_info": True})
    env = make()
    torch.manual_seed(seed)
    cfg = NeuroConfig(E=E, tau=tau, plan_every=1, task_weight=task_weight,
                      **ARMS["neuro_realized"][1])
    pol = NeuroPolicy(env.observation_space, 4, PolicyConfig(), cfg)
    ppo = PPOConfig()
    tr = NeuroTrainer(make, pol, ppo, seed=seed, total_updates=2)
    tr._begin_chunk(0)
    tr.collect()  # q = +inf: fills the calibration buffer
    pol.q.fill_(tr.calibrator.recalibrate(lambda x, c: pol.score(x, c)))
    t0 = time.perf_counter()
    tr.collect()
    dt = time.perf_counter() - t0
    stats = dict(tr._collect_stats)
    tr.close()
    return 1e3 * dt / (ppo.rollout_len * ppo.num_envs), stats, cfg.library().K


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="smon,umon")
    p.add_argument("--reps", type=int, default=2)
    p.add_argument("--out", type=Path, default=RESULTS / "neuro_planning_scale")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for task in a.tasks.split(","):
        for E, tau in SCALES:
            with_p, without, informative, K = [], [], [], 0
            for r in range(a.reps):  # interleaved: planner on, planner off
                ms, stats, K = timed_rollout(task, E, tau, 0.2, seed=r)
                with_p.append(ms)
                informative.append(stats["sets_informative"])
                without.append(timed_rollout(task, E, tau, 0.0, seed=r)[0])
            row = {"task": task, "E": E, "tau": tau, "K": K,
                   "ms_per_step": statistics.median(with_p),
                   "ms_per_step_no_planner": statistics.median(without),
                   "sets_informative": statistics.mean(informative), "reps": a.reps}
            row["ratio"] = row["ms_per_step"] / row["ms_per_step_no_planner"]
            rows.append(row)
            print(row, flush=True)
    prov = provenance({"tasks": a.tasks, "reps": a.reps})
    lines = ["NeuRO acting cost per planning scale (untrained agent, `neuro_realized` config, "
             "planner every step, 16 envs x 64 steps after one calibration rollout; median "
             f"of {a.reps} rollouts; 17x17 houses, m = 2). `OMP_NUM_THREADS=1 python "
             "benchmarks/neuro_planning_scale.py`", "",
             "| task | (E, τ) | paths K | ms / env step, planner | ms / env step, λ_b = 0 | "
             "ratio | sets informative |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['task']} | ({r['E']}, {r['tau']}) | {r['K']} | "
                     f"{r['ms_per_step']:.2f} | {r['ms_per_step_no_planner']:.2f} | "
                     f"{r['ratio']:.1f}× | {r['sets_informative']:.2f} |")
    lines += ["", f"commit {prov['commit']}, code_hash {prov['code_hash']}"]
    atomic_write_text(a.out.with_suffix(".md"), "\n".join(lines) + "\n")
    atomic_write_text(a.out.with_suffix(".json"),
                      json.dumps({"rows": rows, **prov}, indent=1) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
