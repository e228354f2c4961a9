"""NeuRO's evaluation-time sweeps on a trained agent: coverage level α, planner variant, m.

Issue 12's Tables 4, 5 and 7 vary, for an agent trained once, what it is evaluated with:

- ``alpha`` (like Table 4): the sets' threshold recalibrated at level α ∈ ``--alphas`` from
  ``(x_i, true cell)`` pairs of ``--calib-episodes`` episodes on the *training* layouts (acting
  as trained; the test layouts are never used to calibrate), the network and the PICNN as
  trained. Reported with Success / SPL: the empirical coverage of the sets on the evaluation
  episodes' (step, remaining target) pairs and the prediction error (the PICNN's most likely
  cell is not the true one). (The paper retrains per α; this isolates what the set's size does
  to the decisions of one trained agent.)
- ``variant`` (like Table 5): the planner swapped without retraining (S-MON* / S-MON# on S-MON:
  with and without the path-length price κ), the sets and ``q`` as trained.
- ``m`` (like Table 7): evaluated with m = j goals for an agent trained on m = i; with
  ``--baseline`` (e.g. ``oracleegomap`` from ``--baseline-csv``'s run folder) the baseline is
  evaluated on the same episodes, so NeuRO − baseline is paired per episode at every m.

Every configuration of a seed is evaluated on the same episodes as the benchmark's milestone
row (fixed by the seed, ``evaluate_splits(seed=1000 + seed)``; see ``nav_paired.py``), so
differences against the ``trained`` configuration are paired per episode (95 % bootstrap over
episodes within seeds; with several seeds the per-seed means are listed too). When
``--episodes`` equals the CSV's evaluation episodes the ``trained`` configuration must
reproduce the CSV's Success exactly (else nothing is written); fewer episodes evaluate a subset
of the same episodes (the check is then skipped, and said). Per-episode rows go to
``<out>_episodes.csv`` (resumable: a finished (agent, seed, configuration, split) is skipped),
the table to ``<out>.md``; rows carry this code's provenance and the trained cell's commit.

    python benchmarks/neuro_eval_sweeps.py --csv benchmarks/results/nav_neuro.csv \\
        --agent neuro_realized --task smon --seeds 0 --milestone 500000 --episodes 100 \\
        --baseline oracleegomap --baseline-csv benchmarks/results/nav_baselines.csv
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from tbro.io import atomic_write_csv, atomic_write_text  # noqa: E402
from tbro.provenance import provenance  # noqa: E402
from tbro_domains.navigation.agents.neuro import NeuroPolicy  # noqa: E402
from tbro_domains.navigation.agents.neuro_acting import (  # noqa: E402
    evaluate_neuro,
    recalibrated_threshold,
)
from tbro_domains.navigation.agents.ppo import evaluate_policy  # noqa: E402
from tbro_domains.navigation.train import make_env_factory  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nav_paired import bootstrap_ci, csv_rows, load_cell  # noqa: E402,I001

RESULTS = Path(__file__).resolve().parent / "results"
SPLITS = ("test", "test_family")
METRICS = ("success", "spl", "progress", "ppl")
EPISODE_KEYS = ("agent", "seed", "config", "value", "split", "env", "episode", "q", *METRICS,
                "pairs", "covered", "pred_errors")


def configurations(m: int, alphas: list[float], variants: list[str], ms: list[int],
                   trained_variant: str | None) -> list[tuple[str, str]]:
    """(config, value) pairs: ``trained`` first, then the sweeps; ``trained_variant`` None
    (a baseline: no sets, no planner) keeps only ``m``; the trained variant and m are
    ``trained`` itself and not repeated."""
    out = [("trained", "")]
    if trained_variant is not None:
        out += [("alpha", f"{a:g}") for a in alphas]
        out += [("variant", v) for v in variants if v != trained_variant]
    out += [("m", str(j)) for j in ms if j != m]
    return out


def evaluate_config(policy: Any, base: str, task: str, env_args: dict[str, Any], config: str,
                    value: str, split: str, episodes: int, seed: int,
                    q_alpha: dict[str, float]) -> list[dict[str, Any]]:
    """Per-episode rows of one (configuration, split)."""
    args = dict(env_args)
    if config == "m":
        args["m"] = int(value)
    make = make_env_factory(base, task, split=split, **args)
    if not isinstance(policy, NeuroPolicy):
        eps = evaluate_policy(policy, make, episodes, 8, seed=1000 + seed)
        q = math.nan
    else:
        kw: dict[str, Any] = {}
        if config == "alpha":
            kw["q"] = q_alpha[value]
        if config == "variant":
            kw["variant"] = value
        eps = evaluate_neuro(policy, make, episodes, 8, seed=1000 + seed, **kw)
        q = float(kw.get("q", policy.q))
    return [{"config": config, "value": value, "split": split, "q": q, **e} for e in eps]


def pooled(eps: list[dict[str, Any]], key: str) -> float:
    """Pairs-weighted rate of ``key`` (covered / pred_errors) over episodes (NaN: no pairs)."""
    n = sum(float(e.get("pairs") or 0) for e in eps)
    return sum(float(e.get(key) or 0) for e in eps) / n if n else math.nan


def paired(a: list[dict[str, Any]], b: list[dict[str, Any]], metric: str) -> np.ndarray:
    """b − a per episode, matched on (env, episode)."""
    ka = {(int(e["env"]), int(e["episode"])): float(e[metric]) for e in a}
    kb = {(int(e["env"]), int(e["episode"])): float(e[metric]) for e in b}
    if set(ka) != set(kb):
        raise RuntimeError("the two evaluations have different episode keys")
    return np.array([kb[k] - ka[k] for k in sorted(ka)])


Group = dict[tuple[str, str, str, str, int], list[dict[str, Any]]]


def success_diff(groups: Group, split: str, seeds: list[int], cell: tuple[str, str, str],
                 ref: tuple[str, str, str]) -> str:
    """Success of ``cell`` − ``ref`` (agent, config, value) paired per episode over ``seeds``:
    pooled mean and 95 % bootstrap (episodes within seeds), per seed with several seeds;
    "—" where ``ref`` is ``cell`` or was not evaluated for every seed."""
    if cell == ref:
        return "—"
    a = [groups.get((ref[0], split, ref[1], ref[2], sd)) for sd in seeds]
    b = [groups[(cell[0], split, cell[1], cell[2], sd)] for sd in seeds]
    if any(r is None for r in a):
        return "—"
    d = [paired(x, y, "success") for x, y in zip(a, b, strict=True)]
    lo, hi = bootstrap_ci(d)
    per_seed = f" (per seed {', '.join(f'{x.mean():+.3f}' for x in d)})" if len(d) > 1 else ""
    return f"{np.concatenate(d).mean():+.3f} [{lo:+.3f}, {hi:+.3f}]{per_seed}"


def table(eps: list[dict[str, Any]], agent: str, baseline: str | None, title: str) -> str:
    """Markdown: per (split, configuration) the means, the sets' coverage and prediction error,
    and the paired Success difference against ``trained`` (and against the baseline at m)."""
    groups: Group = {}
    for e in eps:
        groups.setdefault((e["agent"], e["split"], e["config"], e["value"], int(e["seed"])),
                          []).append(e)
    lines = [title, "",
             "| split | agent | configuration | seeds | q | Success | SPL | Progress | PPL | "
             "set coverage | prediction error | Success − trained (95 % bootstrap) | "
             "Success − baseline, same m |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    order = ["trained", "alpha", "variant", "m"]
    for split in SPLITS:
        for ag in [agent] + ([baseline] if baseline else []):
            keys = sorted({(c, v) for (a, s, c, v, _) in groups if a == ag and s == split},
                          key=lambda cv: (order.index(cv[0]), cv[1]))
            for c, v in keys:
                seeds = sorted(sd for (a, s, cc, vv, sd) in groups
                               if (a, s, cc, vv) == (ag, split, c, v))
                flat = [e for sd in seeds for e in groups[(ag, split, c, v, sd)]]
                means = {m: np.mean([float(e[m]) for e in flat]) for m in METRICS}
                qs = sorted({float(e["q"]) for e in flat if e["q"] != ""})
                qtxt = ", ".join(f"{x:.3g}" for x in qs if not math.isnan(x)) or "—"
                cov, err = pooled(flat, "covered"), pooled(flat, "pred_errors")
                vs_base = "—"
                if baseline and ag == agent and c in ("trained", "m"):
                    vs_base = success_diff(groups, split, seeds, (ag, c, v), (baseline, c, v))
                lines.append(
                    f"| {split} | {ag} | {c if not v else f'{c} = {v}'} | {len(seeds)} | "
                    f"{qtxt} | " + " | ".join(f"{means[m]:.3f}" for m in METRICS)
                    + f" | {'—' if math.isnan(cov) else f'{cov:.3f}'} | "
                    f"{'—' if math.isnan(err) else f'{err:.3f}'} | "
                    f"{success_diff(groups, split, seeds, (ag, c, v), (ag, 'trained', ''))} | "
                    f"{vs_base} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--csv", type=Path, default=RESULTS / "nav_neuro.csv",
                   help="the benchmark CSV whose run folder holds the NeuRO policies")
    p.add_argument("--agent", default="neuro_realized")
    p.add_argument("--task", default="smon", choices=("smon", "umon"))
    p.add_argument("--seeds", default="0")
    p.add_argument("--milestone", type=int, default=2_000_000)
    p.add_argument("--episodes", type=int, default=None,
                   help="evaluation episodes per split (default: the CSV's)")
    p.add_argument("--calib-episodes", type=int, default=50)
    p.add_argument("--alphas", default="0.01,0.05,0.1,0.2")
    p.add_argument("--variants", default=None,
                   help="planner variants (default: s_mon_star,s_mon_sharp on smon, none on umon)")
    p.add_argument("--eval-m", default="1,2,3")
    p.add_argument("--splits", default=",".join(SPLITS))
    p.add_argument("--baseline", default=None, help="e.g. oracleegomap (evaluated at every m)")
    p.add_argument("--baseline-csv", type=Path, default=RESULTS / "nav_baselines.csv")
    p.add_argument("--plan-every", type=int, default=4)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--table-only", action="store_true")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    if a.calib_episodes < 1:
        p.error("--calib-episodes must be >= 1")
    splits = [s for s in a.splits.split(",") if s]
    if not splits or set(splits) - set(SPLITS):
        p.error(f"--splits must name some of {SPLITS}")
    alphas = [float(x) for x in a.alphas.split(",") if x]
    if any(not 0 < x < 1 for x in alphas):
        p.error("--alphas must be in (0, 1)")
    variants = (a.variants.split(",") if a.variants is not None
                else (["s_mon_star", "s_mon_sharp"] if a.task == "smon" else []))
    ms = [int(x) for x in a.eval_m.split(",") if x]
    seeds = [int(s) for s in a.seeds.split(",")]
    out = a.out or RESULTS / f"neuro_eval_sweeps_{a.agent}_{a.task}_{a.milestone}"
    ep_path = out.with_name(out.name + "_episodes.csv")
    prov = provenance({"agent": a.agent, "task": a.task, "milestone": a.milestone,
                       "calib_episodes": a.calib_episodes})
    have = csv_rows(ep_path) if ep_path.exists() else []
    other = {r["code_hash"] for r in have} - {prov["code_hash"]}
    if other and not a.table_only:
        raise SystemExit(f"{ep_path} holds rows of other code (code_hash {sorted(other)}); use a "
                         "new --out")
    cells = [(a.agent, a.csv)] + ([(a.baseline, a.baseline_csv)] if a.baseline else [])
    done = {(r["agent"], int(r["seed"]), r["config"], r["value"], r["split"]) for r in have}
    notes: list[str] = []
    for seed in seeds if not a.table_only else []:
        for agent, path in cells:
            rows = [r for r in csv_rows(path) if r["agent"] == agent and r["task"] == a.task
                    and int(r["seed"]) == seed and int(r["milestone"]) == a.milestone]
            by_split = {r["split"]: r for r in rows}
            if set(splits) - set(by_split):
                raise SystemExit(f"{path}: no milestone-{a.milestone} rows of {agent} ({a.task}, "
                                 f"seed {seed}) for every split")
            row = by_split[splits[0]]
            episodes = a.episodes or int(row["eval_episodes"])
            policy, base, env_args = load_cell(agent, a.task, seed, a.milestone, row,
                                               path.with_name(path.stem + "_run"), a.plan_every)
            neuro = isinstance(policy, NeuroPolicy)
            q_alpha: dict[str, float] = {}
            configs = configurations(env_args["m"], alphas, variants, ms,
                                     policy.neuro.resolved_variant(a.task) if neuro else None)
            todo = [(c, v, s) for c, v in configs for s in splits
                    if (agent, seed, c, v, s) not in done]
            if neuro and any(c == "alpha" for c, _, _ in todo):
                pairs: list[tuple[torch.Tensor, torch.Tensor]] = []
                make = make_env_factory(base, a.task, split="train", **env_args)
                evaluate_neuro(policy, make, a.calib_episodes, 8, seed=2000 + seed, pairs=pairs)
                q_alpha = {f"{x:g}": recalibrated_threshold(policy, pairs, x) for x in alphas}
                print(f"{agent} seed {seed}: q as trained {float(policy.q):.4g}; recalibrated "
                      f"on {sum(len(c) for _, c in pairs)} training pairs: {q_alpha}", flush=True)
            for c, v, s in todo:
                eps = evaluate_config(policy, base, a.task, env_args, c, v, s, episodes, seed,
                                      q_alpha)
                got = float(np.mean([e["success"] for e in eps]))
                if c == "trained":
                    want = float(by_split[s]["success_mean"])
                    if episodes == int(by_split[s]["eval_episodes"]):
                        if abs(got - want) > 1e-9:
                            raise SystemExit(f"{agent} seed {seed} {s}: re-evaluation gives "
                                             f"Success {got:.4f}, the CSV {want:.4f}; the policy "
                                             "or the episodes differ, nothing written")
                    else:
                        notes.append(f"{agent} seed {seed} {s}: {episodes} of the CSV's "
                                     f"{by_split[s]['eval_episodes']} episodes (a subset), so "
                                     "the CSV's Success was not checked")
                print(f"{agent} seed {seed} {s} {c} {v}: success {got:.3f}", flush=True)
                new = [{**{k: e.get(k, "") for k in EPISODE_KEYS}, "agent": agent, "seed": seed,
                        "trained_commit": row["commit"], "trained_code_hash": row["code_hash"],
                        **prov} for e in eps]
                have = have + new
                atomic_write_csv(ep_path, have)
                done.add((agent, seed, c, v, s))
    if not have:
        raise SystemExit(f"{ep_path} has no rows yet")
    title = (f"NeuRO evaluation-time sweeps: {a.agent}, {a.task}, milestone {a.milestone:,} "
             f"frames (`python benchmarks/neuro_eval_sweeps.py`); the same evaluation episodes "
             f"for every configuration of a seed; α: q recalibrated on {a.calib_episodes} "
             "training-layout episodes; set coverage and prediction error pooled over the "
             "episodes' (step, remaining target) pairs. Commit "
             f"{', '.join(sorted({r['commit'] for r in have}))}, code_hash "
             f"{', '.join(sorted({r['code_hash'] for r in have}))}; trained at "
             f"{', '.join(sorted({r['trained_commit'] for r in have}))}.")
    text = table(have, a.agent, a.baseline, title)
    if notes:
        text += "\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    atomic_write_text(out.with_suffix(".md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
