"""How the trained baselines' evaluation episodes end: which FOUND press ends them, and where.

``nav_baselines.py`` reports Success; ``nav_episode_phases.py`` shows (from training curves)
that OracleEgoMap+aux finds the first of two goals as often as OracleEgoMap but the second less
often. This script re-evaluates committed milestone policies on the benchmark's own evaluation
episodes (the same seeds, envs and action sampling as ``evaluate_policy``; the per-split
Success must reproduce the CSV's, else it refuses) with the envs' privileged labels on, and
classifies every episode by how it ended:

- ``success``: every goal found;
- ``step limit``: truncated at ``max_steps``;
- a wrong FOUND (the current goal not within the success radius) while looking for goal
  ``g`` (1 = the first, 2 = the second, ...), split by the state just before the press:
  ``at a found goal`` (within one cell, 8-neighbourhood, of a goal already found: pressing
  again where the last goal was), ``goal seen`` (the current goal's cell has been in view:
  it is on the agent's map), ``goal unseen`` (it has not).

Rows per (agent, seed, split), pooled over seeds in the table; the labels never reach the
policy (its observations are those of training).

    python benchmarks/nav_found_errors.py --agents oracleegomap,oracleegomap_aux --task smon
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nav_paired import csv_rows, load_cell  # noqa: E402

from tbro.provenance import provenance  # noqa: E402
from tbro.report import write_table  # noqa: E402
from tbro_domains.navigation.agents.ppo import (  # noqa: E402
    finished_episode_metrics,
    make_vector_env,
    obs_to_tensors,
    sample_actions,
)
from tbro_domains.navigation.train import make_env_factory  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
FOUND = 0
KINDS = ("at a found goal", "goal seen", "goal unseen")


def classify_found(priv: dict[str, Any], i: int, radius: float) -> str | None:
    """None for a correct FOUND of env ``i`` (the current goal within ``radius``, geodesic),
    else the wrong press's kind (see the module docstring), from its pre-action labels."""
    if float(priv["distance"][i]) <= radius:
        return None
    pos = np.asarray(priv["agent_pos"][i])
    found = np.asarray(priv["found"][i], dtype=bool)
    goals = np.asarray(priv["goal_positions"][i])
    if found.any() and (np.abs(goals[found] - pos).max(axis=1) <= 1).any():
        return KINDS[0]
    return KINDS[1] if int(priv["seen"][i]) else KINDS[2]


def episode_endings(policy: Any, make_env: Any, episodes: int, seed: int, radius: float,
                    num_envs: int = 8) -> list[dict[str, Any]]:
    """``evaluate_policy``'s loop (same quota per env, env seeds and action generator), with
    each episode's ending recorded: ``success``, ``steps``, ``goals_found``, ``goal`` (the goal
    being looked for at the end, 1-based), ``ending`` ("success", "step limit" or a wrong-FOUND
    kind)."""
    num_envs = max(1, min(num_envs, episodes))
    quota = [episodes // num_envs + (1 if i < episodes % num_envs else 0) for i in range(num_envs)]
    envs = make_vector_env(make_env, num_envs)
    gen = torch.Generator().manual_seed(int(seed))
    out: list[list[dict[str, Any]]] = [[] for _ in range(num_envs)]
    try:
        obs, infos = envs.reset(seed=[int(seed) * 10_007 + i for i in range(num_envs)])
        o = obs_to_tensors(obs)
        h = policy.initial_state(num_envs)
        masks = torch.zeros(num_envs)
        with torch.no_grad():
            while any(len(out[i]) < quota[i] for i in range(num_envs)):
                logits, _, h = policy.step({k: o[k] for k in policy.obs_keys}, h, masks)
                a = sample_actions(logits, gen, False)
                priv = infos["privileged"]
                kind = {int(i): classify_found(priv, int(i), radius)
                        for i in np.flatnonzero(a.numpy() == FOUND)}
                goal = np.asarray(priv["found"], dtype=bool).sum(axis=1) + 1
                obs, _, term, trunc, infos = envs.step(a.numpy())
                done = np.logical_or(term, trunc)
                for i in np.flatnonzero(done):
                    i = int(i)
                    if len(out[i]) >= quota[i]:
                        continue
                    met = finished_episode_metrics(infos, i)
                    success = float(met["success"])
                    if success >= 1.0:
                        ending = "success"
                    elif trunc[i] and not term[i]:
                        ending = "step limit"
                    else:
                        ending = kind.get(i)
                        if ending is None:
                            raise RuntimeError(f"env {i}: episode ended by a correct FOUND "
                                               "without success (unexpected)")
                    out[i].append({"env": i, "episode": len(out[i]), "success": success,
                                   "steps": int(met["steps"]),
                                   "goals_found": int(met["goals_found"]),
                                   "goal": int(goal[i]), "ending": ending})
                o = obs_to_tensors(obs)
                masks = torch.as_tensor(1.0 - done.astype(np.float32))
    finally:
        envs.close()
    return [e for per_env in out for e in per_env]


def table(per_episode: pd.DataFrame, m: int) -> pd.DataFrame:
    """Share of episodes per ending, per (split, agent), pooled over seeds."""
    rows = []
    for (split, agent), g in per_episode.groupby(["split", "agent"], sort=True):
        n = len(g)
        row: dict[str, Any] = {"split": split, "agent": agent,
                               "seeds": ",".join(str(s) for s in sorted(g["seed"].unique())),
                               "episodes": n, "success": float((g["ending"] == "success").mean()),
                               "step_limit": float((g["ending"] == "step limit").mean())}
        for goal in range(1, m + 1):
            at = g[g["goal"] == goal]
            row[f"reached_goal{goal}"] = float((g["goal"] >= goal).mean())
            for kind in KINDS:
                row[f"goal{goal}: {kind}"] = float((at["ending"] == kind).sum() / n)
        rows.append(row)
    return pd.DataFrame(rows)


def columns(m: int) -> list[tuple[str, str]]:
    """(table column, markdown header) after the fixed ones, goal by goal."""
    out = []
    for goal in range(1, m + 1):
        out.append((f"reached_goal{goal}", f"looked for goal {goal}"))
        out += [(f"goal{goal}: {k}", f"goal {goal}: wrong FOUND {k}") for k in KINDS]
    return out


def markdown(tab: pd.DataFrame, m: int, milestone: int, task: str) -> str:
    cols = columns(m)
    lines = [f"How evaluation episodes end ({task}, m = {m}, milestone {milestone:,} frames; "
             "`python benchmarks/nav_found_errors.py`): shares of all episodes, pooled over "
             "seeds. `looked for goal g`: the episode found g − 1 goals; `goal g: wrong FOUND "
             "…`: it ended by a FOUND press while looking for goal g, by the state before the "
             "press — at a goal already found (within one cell), with goal g's cell seen (on "
             "the map), or unseen.", "",
             "| split | agent | seeds | episodes | success | step limit | "
             + " | ".join(h for _, h in cols) + " |",
             "|" + "---|" * (6 + len(cols))]
    for _, r in tab.iterrows():
        lines.append(f"| {r['split']} | {r['agent']} | {r['seeds']} | {r['episodes']} | "
                     f"{r['success']:.3f} | {r['step_limit']:.3f} | "
                     + " | ".join(f"{r[c]:.3f}" for c, _ in cols) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--csv", type=Path, default=RESULTS / "nav_baselines.csv")
    p.add_argument("--agents", default="oracleegomap,oracleegomap_aux")
    p.add_argument("--task", default="smon", choices=("smon", "umon"))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--splits", default="test")
    p.add_argument("--milestone", type=int, default=2_000_000)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = csv_rows(a.csv)
    run_root = a.csv.with_name(a.csv.stem + "_run")
    prov = provenance()
    code = prov["code_hash"]
    per_episode = []
    m = None
    for agent in a.agents.split(","):
        for seed in [int(s) for s in a.seeds.split(",")]:
            mine = {r["split"]: r for r in rows if r["agent"] == agent and r["task"] == a.task
                    and int(r["seed"]) == seed and int(r["milestone"]) == a.milestone}
            for split in a.splits.split(","):
                if split not in mine:
                    raise SystemExit(f"{a.csv} has no row for {agent} {a.task} seed {seed} "
                                     f"{split} at milestone {a.milestone}")
                row = mine[split]
                if row["code_hash"] != code:
                    raise SystemExit(f"the rows were produced by code {row['code_hash']}, this "
                                     f"checkout is {code}: run it in that commit's checkout")
                policy, base, env_args = load_cell(agent, a.task, seed, a.milestone, row,
                                                   run_root, plan_every=4)
                env_args["env_kwargs"] = {**env_args["env_kwargs"], "privileged_info": True}
                make = make_env_factory(base, a.task, split=split, **env_args)
                radius = float(make().unwrapped.success_radius)
                eps = episode_endings(policy, make, int(row["eval_episodes"]), 1000 + seed,
                                      radius)
                got = float(np.mean([e["success"] for e in eps]))
                want = float(row["success_mean"])
                if abs(got - want) > 1e-9:
                    raise SystemExit(f"{agent} seed {seed} {split}: re-evaluation Success "
                                     f"{got:.4f} differs from the CSV's {want:.4f}; not the "
                                     "benchmark's episodes")
                print(f"{agent} seed {seed} {split}: success {got:.4f} (CSV {want:.4f})",
                      flush=True)
                m = int(row["m"])
                per_episode += [{"agent": agent, "seed": seed, "split": split, **e} for e in eps]
    df = pd.DataFrame(per_episode)
    tab = table(df, m)
    md = markdown(tab, m, a.milestone, a.task)
    md += f"\ncommit {prov['commit']}, code_hash {code}\n"
    out = a.out or RESULTS / f"nav_found_errors_{a.task}"
    write_table(out, tab, md.rstrip("\n"))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
