"""Paired comparison of two navigation agents on the same evaluation episodes.

``nav_baselines.py`` evaluates every (agent, seed) cell on episodes fixed by the seed alone
(``evaluate_splits(seed=1000 + seed)``: env ``i`` of the vector env is reset with a seed of its
own and its ``j``-th episode is the same layout, start and goals whatever the agent does — the
env draws randomness only at reset; ``tests/benchmarks/test_nav_paired.py`` checks it). So two
agents trained with the same seed can be compared episode by episode. This script reloads each
cell's committed ``policy_<milestone>.pt``, re-evaluates it exactly as the benchmark did (and
checks that the per-split means reproduce the CSV's rows), pairs the episodes by
``(split, env, episode)`` and reports, per split, the per-seed mean differences B − A of
Success / SPL / Progress and the pooled mean over seeds × episodes with a 95 % bootstrap
interval (episodes resampled within each seed: the interval covers the evaluation episodes'
noise for these trained networks; the spread over training seeds — network init and training
rollouts — is the per-seed column, and with 3 seeds a t-interval over them is also given).

Run it in the checkout whose code produced the CSV (the policies are rebuilt by that code)::

    python benchmarks/nav_paired.py --a oracleegomap --b oraclemap --task smon --seeds 0 \
        [--csv benchmarks/results/nav_baselines.csv] [--milestone 2000000]

Writes ``benchmarks/results/nav_paired_<b>_vs_<a>_<task>[_<milestone>].{md,json}`` (the suffix,
e.g. ``_4m``, for milestones other than 2M), or ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from tbro.io import atomic_write_text  # noqa: E402
from tbro.provenance import provenance  # noqa: E402
from tbro_domains.navigation.agents import PolicyConfig  # noqa: E402
from tbro_domains.navigation.train import (  # noqa: E402
    build_policy,
    evaluate_splits,
    make_env_factory,
)

RESULTS = Path(__file__).resolve().parent / "results"
SPLITS = ("test", "test_family")
METRICS = ("success", "spl", "progress")
BASELINES = ("nomap", "oraclemap", "oracleegomap", "oracleegomap_aux")
#: settings of nav_baselines.py that its rows do not record (its defaults)
CROP_SIZE, HIDDEN, N_TRAIN_LAYOUTS = 15, 128, 20


def resolve(agent: str, plan_every: int) -> tuple[str, Any]:
    """(env-side agent, NeuroConfig or None); NeuRO arms via nav_baselines (imported only
    then, so baseline-only checkouts work)."""
    if agent in BASELINES:
        return agent, None
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from nav_baselines import resolve_agent

    base, neuro, _ = resolve_agent(agent, plan_every)
    return base, neuro


def csv_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        raise SystemExit(f"--csv {path} does not exist")
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def load_cell(agent: str, task: str, seed: int, milestone: int, row: dict[str, str],
              run_root: Path, plan_every: int) -> tuple[Any, str, dict[str, Any]]:
    """(policy, env-side agent, env args) of a cell's milestone policy, rebuilt as trained."""
    base, neuro = resolve(agent, plan_every)
    env_args = dict(m=int(row["m"]), k=int(row["k"]), max_steps=int(row["max_steps"]),
                    crop_size=CROP_SIZE,
                    env_kwargs={"size": int(row["size"]), "n_train_layouts": N_TRAIN_LAYOUTS,
                                "layout_family": row["layout_family"]})
    path = run_root / f"{agent}_{task}_seed{seed}" / f"policy_{milestone}.pt"
    if not path.exists():
        raise SystemExit(f"{path} is missing (train the cell to milestone {milestone} first)")
    make_train = make_env_factory(base, task, split="train", **env_args)
    kw = {} if neuro is None else {"neuro": neuro}  # baseline-only checkouts lack the keyword
    policy = build_policy(base, make_train, PolicyConfig(hidden=HIDDEN), seed, **kw)
    policy.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    return policy, base, env_args


def evaluate_cell(agent: str, task: str, seed: int, milestone: int, row: dict[str, str],
                  run_root: Path, plan_every: int) -> list[dict[str, Any]]:
    """Per-episode rows of one cell's milestone policy, evaluated as nav_baselines does."""
    policy, base, env_args = load_cell(agent, task, seed, milestone, row, run_root, plan_every)
    factories = {s: make_env_factory(base, task, split=s, **env_args) for s in SPLITS}
    episodes = int(row["eval_episodes"])
    eps, _ = evaluate_splits(policy, factories, episodes, seed=1000 + seed)
    return eps


def pair(a: list[dict[str, Any]], b: list[dict[str, Any]], split: str
         ) -> dict[str, np.ndarray]:
    """B − A per episode of ``split``, matched on (env, episode)."""
    ka = {(int(e["env"]), int(e["episode"])): e for e in a if e["split"] == split}
    kb = {(int(e["env"]), int(e["episode"])): e for e in b if e["split"] == split}
    if set(ka) != set(kb):
        raise RuntimeError(f"{split}: the two evaluations have different episode keys")
    keys = sorted(ka)
    return {m: np.array([float(kb[k][m]) - float(ka[k][m]) for k in keys]) for m in METRICS}


def bootstrap_ci(per_seed: list[np.ndarray], n_boot: int = 2000, seed: int = 0
                 ) -> tuple[float, float]:
    """95 % interval of the pooled mean, episodes resampled within each seed."""
    rng = np.random.default_rng(seed)
    total = sum(len(d) for d in per_seed)
    stats = np.empty(n_boot)
    for i in range(n_boot):
        stats[i] = sum(d[rng.integers(0, len(d), len(d))].sum() for d in per_seed) / total
    lo, hi = np.quantile(stats, [0.025, 0.975])
    return float(lo), float(hi)


def t_interval(x: np.ndarray) -> tuple[float, float]:
    """95 % t-interval of the mean of the per-seed differences (NaN below two seeds)."""
    from scipy import stats

    if len(x) < 2:
        return math.nan, math.nan
    h = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    return float(x.mean() - h), float(x.mean() + h)


def default_out(a: str, b: str, task: str, milestone: int) -> Path:
    """``nav_paired_<b>_vs_<a>_<task>``, with ``_<milestone>`` (``_4m``, ``_500k``) unless the
    milestone is the first table's 2M, so that pairings at other budgets sit beside it."""
    stem = f"nav_paired_{b}_vs_{a}_{task}"
    if milestone != 2_000_000:
        if milestone % 1_000_000 == 0:
            stem += f"_{milestone // 1_000_000}m"
        elif milestone % 1_000 == 0:
            stem += f"_{milestone // 1_000}k"
        else:
            stem += f"_{milestone}"
    return RESULTS / stem


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--csv", type=Path, default=RESULTS / "nav_baselines.csv")
    p.add_argument("--a", required=True, help="the reference agent (e.g. oracleegomap)")
    p.add_argument("--b", required=True, help="the agent compared with it")
    p.add_argument("--task", default="smon", choices=("smon", "umon"))
    p.add_argument("--seeds", default=None, help="default: every seed both have at the milestone")
    p.add_argument("--milestone", type=int, default=2_000_000)
    p.add_argument("--plan-every", type=int, default=4)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = csv_rows(a.csv)

    def cell_rows(agent: str) -> dict[int, dict[str, dict[str, str]]]:
        out: dict[int, dict[str, dict[str, str]]] = {}
        for r in rows:
            if (r["agent"] == agent and r["task"] == a.task
                    and int(r["milestone"]) == a.milestone):
                out.setdefault(int(r["seed"]), {})[r["split"]] = r
        return out

    ra, rb = cell_rows(a.a), cell_rows(a.b)
    common = sorted(set(ra) & set(rb))
    seeds = common if a.seeds is None else [int(s) for s in a.seeds.split(",")]
    missing = [s for s in seeds if s not in common]
    if not seeds or missing:
        raise SystemExit(f"no rows at milestone {a.milestone} for both {a.a} and {a.b} "
                         f"({a.task}) at seeds {missing or seeds}; both have {common}")
    codes = {r["code_hash"] for s in seeds for rr in (ra[s], rb[s]) for r in rr.values()}
    here = provenance()["code_hash"]
    if codes != {here}:
        raise SystemExit(f"the rows' code_hash {sorted(codes)} is not this checkout's ({here}): "
                         "run in the checkout that produced them")
    run_root = a.csv.with_name(a.csv.stem + "_run")
    diffs: dict[str, list[dict[str, np.ndarray]]] = {s: [] for s in SPLITS}
    reproduced = []
    for seed in seeds:
        evals = {}
        for agent, rr in ((a.a, ra[seed]), (a.b, rb[seed])):
            eps = evaluate_cell(agent, a.task, seed, a.milestone, next(iter(rr.values())),
                                run_root, a.plan_every)
            for split in SPLITS:
                got = float(np.mean([float(e["success"]) for e in eps if e["split"] == split]))
                want = float(rr[split]["success_mean"])
                reproduced.append(abs(got - want) < 1e-9)
                print(f"{agent} seed {seed} {split}: success {got:.4f} (CSV {want:.4f})",
                      flush=True)
            evals[agent] = eps
        for split in SPLITS:
            diffs[split].append(pair(evals[a.a], evals[a.b], split))
    if not all(reproduced):
        raise SystemExit("re-evaluation did not reproduce the CSV's means: the episodes or the "
                         "policies differ from the benchmark's; nothing written")
    out_rows = []
    for split in SPLITS:
        for m in METRICS:
            per_seed = [d[m] for d in diffs[split]]
            means = np.array([x.mean() for x in per_seed])
            pooled = float(np.concatenate(per_seed).mean())
            lo, hi = bootstrap_ci(per_seed)
            tlo, thi = t_interval(means)
            out_rows.append({"split": split, "metric": m, "seeds": seeds,
                             "episodes_per_seed": [len(x) for x in per_seed],
                             "per_seed": [round(float(x), 4) for x in means], "mean": pooled,
                             "ci_lo": lo, "ci_hi": hi, "t_lo": tlo, "t_hi": thi,
                             "b_better_frac": float(np.mean(np.concatenate(per_seed) > 0)),
                             "a_better_frac": float(np.mean(np.concatenate(per_seed) < 0))})
    prov = provenance({"a": a.a, "b": a.b, "task": a.task, "seeds": seeds,
                       "milestone": a.milestone})
    title = (f"{a.b} − {a.a}, {a.task}, milestone {a.milestone:,} frames, seeds "
             f"{','.join(map(str, seeds))}: paired per evaluation episode (same episodes for "
             "both, fixed by the seed); re-evaluation reproduced the CSV's means exactly.")
    lines = [title, "",
             "| split | metric | per seed B − A | pooled B − A | 95 % bootstrap (episodes) | "
             "95 % t over seeds | B better / A better (episodes) |",
             "|---|---|---|---|---|---|---|"]
    for r in out_rows:
        t = ("—" if math.isnan(r["t_lo"]) else f"[{r['t_lo']:+.3f}, {r['t_hi']:+.3f}]")
        lines.append(f"| {r['split']} | {r['metric']} | "
                     f"{', '.join(f'{x:+.3f}' for x in r['per_seed'])} | {r['mean']:+.3f} | "
                     f"[{r['ci_lo']:+.3f}, {r['ci_hi']:+.3f}] | {t} | "
                     f"{r['b_better_frac']:.2f} / {r['a_better_frac']:.2f} |")
    lines += ["", f"commit {prov['commit']}, code_hash {prov['code_hash']}, "
              f"config_hash {prov['config_hash']}"]
    out = a.out or default_out(a.a, a.b, a.task, a.milestone)
    atomic_write_text(out.with_suffix(".md"), "\n".join(lines) + "\n")
    atomic_write_text(out.with_suffix(".json"),
                      json.dumps({"rows": out_rows, **prov}, indent=1) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
