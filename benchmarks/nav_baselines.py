"""MultiON baselines at a real frame budget: NoMap, OracleMap, OracleEgoMap, OracleEgoMap+aux.

Each (agent, task, seed) cell trains PPO + GRU on the training layouts with ``train_seed`` (the
code path of ``tbro run navigation``) and is evaluated at every *milestone* of ``--milestones``
(frames) on ``--eval-episodes`` episodes of the unseen ``test`` layouts and of the held-out
``test_family`` (BSP) layouts — Success / Progress / SPL / PPL. The learning rate is constant,
so training to a later milestone continues the same run (chunked PPO: training on from a
milestone's checkpoint gives the same parameters as one uninterrupted run), and the budget can be
raised later without retraining. The training-layout Success near each milestone (episodes of
the last ``--plateau-window`` frames) shows whether the curve has flattened.

Several workers may run the same command at once (one per core): a worker takes a cell under
an advisory lock (``<cell>.lock``, released when the worker dies) and skips cells another
worker holds; CSV writes are locked too. Resumable at every level:
``<csv stem>_run/<agent>_<task>_seed<S>/`` holds the checkpoint (every chunk of 10 PPO
updates), ``policy_<frames>.pt`` per milestone and the learning curve; a (cell, milestone)
already in the CSV is skipped. Rows carry commit, code and config hash and
versions; rows of other code are refused (use a new ``--out``). Same seed -> same numbers.

Defaults: 17x17 houses (20 training layouts), m = 2 of k = 8 objects, 500-step limit, PPO
defaults of ``PPOConfig`` (16 envs x 64 steps, 2 epochs x 4 minibatches), lr 5e-4 constant
(not tuned: between MultiON's 2.5e-4 and the 1e-3 with which OracleEgoMap learns m = 1 on
11x11 houses in ~100k frames in ``nav_ppo_learning.py``), milestones 0.5M / 1M / 2M frames, 500
evaluation episodes per split.

NeuRO runs under the same protocol (issue 12's main table): ``--agents`` also takes the arms of
``neuro_pilot.py`` (``neuro_realized``, ``nominal_planner_realized``, ``eto_env_only``, ...; the
planner every ``--plan-every`` steps), whose rows add the target sets' empirical coverage over
the last 10 updates. A NeuRO table needs its OracleEgoMap rows from the same code: give it its
own ``--out`` and list ``oracleegomap`` with the arms.

    python benchmarks/nav_baselines.py                           # every cell, seed-major
    python benchmarks/nav_baselines.py --agents oracleegomap --tasks smon --seeds 0
    python benchmarks/nav_baselines.py --table-only              # table + curves from the CSV
    python benchmarks/nav_baselines.py --agents oracleegomap,neuro_realized --tasks smon \
        --seeds 0 --out benchmarks/results/nav_neuro.csv          # NeuRO next to its baseline
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import fcntl
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tbro.io import atomic_torch_save, atomic_write_csv, atomic_write_text
from tbro.provenance import provenance
from tbro_domains.navigation.agents import PolicyConfig, PPOConfig
from tbro_domains.navigation.train import (
    METRICS,
    evaluate_splits,
    make_env_factory,
    total_updates_for,
    train_seed,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from neuro_pilot import ARMS as NEURO_ARMS  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
AGENT_NAMES = {
    "nomap": "NoMap",
    "oraclemap": "OracleMap",
    "oracleegomap": "OracleEgoMap",
    "oracleegomap_aux": "OracleEgoMap+aux",
}
NEURO_NAMES = {
    "neuro_realized": "NeuRO (realized task loss)",
    "nominal_planner_realized": "NeuRO, nominal planner",
    "eto_env_only": "NeuRO, ETO sets",
    "neuro_realized_gated": "NeuRO (realized, planner gated on the sets)",
    "nominal_planner_realized_gated": "NeuRO, nominal planner, gated",
    "neuro_realized_clip": "NeuRO (realized, per-module gradient clip)",
}
SPLITS = ("test", "test_family")


def agent_order(agent: str) -> tuple[int, str]:
    """Sort key of agents in tables and plots: the baselines, then the NeuRO arms, then others."""
    order = list(AGENT_NAMES) + list(NEURO_ARMS)
    return (order.index(agent) if agent in order else len(order), agent)


CURVE_KEYS = ("update", "frames", "episodes", "ep_return", "ep_success", "ep_progress", "fps")


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@contextlib.contextmanager
def locked(path: Path, block: bool = True) -> Iterator[bool]:
    """An advisory lock on ``path`` (released when the process dies, so never stale); yields
    False instead of waiting when ``block`` is False and another process holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def append_rows(path: Path, new: list[dict[str, Any]]) -> None:
    """Append rows under the CSV's lock (several workers may share one ``--out``)."""
    with locked(path.with_name(path.name + ".lock")):
        atomic_write_csv(path, read_rows(path) + new)


def setting(args: argparse.Namespace) -> dict[str, Any]:
    """Everything a cell's training depends on besides (agent, task, seed)."""
    return {
        "m": args.m, "k": args.k, "max_steps": args.max_steps, "size": args.size,
        "n_train_layouts": args.n_train_layouts, "layout_family": args.layout_family,
        "lr": args.lr, "crop_size": args.crop_size, "hidden": args.hidden,
        "ppo": {"num_envs": args.num_envs, "rollout_len": args.rollout_len},
        **({"device": args.device} if args.device != "cpu" else {}),
    }


def resolve_agent(agent: str, plan_every: int) -> tuple[str, Any, dict[str, Any]]:
    """``(env-side agent, NeuroConfig or None, extra config keys)`` of a baseline or NeuRO arm;
    baselines get no extra keys, so their config hash (and resumable checkpoints) are those of
    the baseline-only script."""
    if agent in AGENT_NAMES:
        return agent, None, {}
    if agent in NEURO_ARMS and NEURO_ARMS[agent][1] is not None:
        from tbro_domains.navigation.agents.neuro import NeuroConfig

        base, overrides = NEURO_ARMS[agent]
        return base, NeuroConfig(plan_every=plan_every, **overrides), {
            "neuro": overrides, "plan_every": plan_every}
    known = list(AGENT_NAMES) + [a for a, (_, o) in NEURO_ARMS.items() if o is not None]
    raise ValueError(f"--agents: unknown agent {agent!r}; known: {', '.join(known)}")


def agent_label(agent: str) -> str:
    return AGENT_NAMES.get(agent) or NEURO_NAMES.get(agent) or agent


def milestone_updates(frames: int, ppo: PPOConfig) -> int:
    """PPO updates of a milestone, rounded up to whole chunks (so it can be resumed from)."""
    n = total_updates_for(frames, ppo)
    return -(-n // ppo.chunk_updates) * ppo.chunk_updates


def plateau_success(curve: list[dict[str, Any]], frames: int, window: int) -> float:
    """Episode-weighted training Success over the updates in (frames - window, frames]."""
    rs = [r for r in curve if frames - window < r["frames"] <= frames]
    n = np.array([r["episodes"] for r in rs], dtype=float)
    s = np.array([r.get("ep_success", np.nan) for r in rs], dtype=float)
    ok = n > 0
    return float((s[ok] * n[ok]).sum() / n[ok].sum()) if ok.any() else float("nan")


def run_cell(
    agent: str, task: str, seed: int, milestones: list[int], done: set[int],
    args: argparse.Namespace,
) -> None:
    """Train (resuming) to each milestone not in ``done``; evaluate and append its rows."""
    base_agent, neuro, extra = resolve_agent(agent, args.plan_every)
    env_args = dict(
        m=args.m, k=args.k, max_steps=args.max_steps, crop_size=args.crop_size,
        env_kwargs={"size": args.size, "n_train_layouts": args.n_train_layouts,
                    "layout_family": args.layout_family},
    )
    make_train = make_env_factory(base_agent, task, split="train", **env_args)
    factories = {s: make_env_factory(base_agent, task, split=s, **env_args) for s in SPLITS}
    ppo = PPOConfig(num_envs=args.num_envs, rollout_len=args.rollout_len, lr=args.lr,
                    linear_decay=False)
    pol_cfg = PolicyConfig(hidden=args.hidden)
    cfg = {**setting(args), "agent": agent, "task": task, **extra}
    run_dir = args.out.with_name(args.out.stem + "_run") / f"{agent}_{task}_seed{seed}"
    for frames in milestones:
        if frames in done:
            continue
        n_updates = milestone_updates(frames, ppo)
        t0 = time.perf_counter()
        policy, curve = train_seed(base_agent, make_train, pol_cfg, ppo,
                                   n_updates * ppo.frames_per_update, seed, run_dir=run_dir,
                                   meta=cfg, device=args.device, neuro=neuro)
        train_s = time.perf_counter() - t0
        atomic_torch_save(policy.state_dict(), run_dir / f"policy_{frames}.pt")
        t1 = time.perf_counter()
        _, summary = evaluate_splits(policy, factories, args.eval_episodes, seed=1000 + seed)
        eval_s = time.perf_counter() - t1
        trained = curve[-1]["frames"]
        base = {
            "agent": agent, "task": task, "seed": seed, "milestone": frames,
            "frames": trained, "m": args.m, "k": args.k, "max_steps": args.max_steps,
            "size": args.size, "layout_family": args.layout_family, "lr": args.lr,
            "train_success_window": round(plateau_success(curve, trained, args.plateau_window),
                                          4),
            "train_seconds_since_last": round(train_s, 1), "eval_seconds": round(eval_s, 1),
        }
        if neuro is not None:
            cov = [r["coverage"] for r in curve[-10:] if "coverage" in r]
            base["coverage_last10"] = round(float(np.median(cov)), 4) if cov else float("nan")
            base["plan_every"] = args.plan_every
        new = []
        for split in SPLITS:
            s = summary[split]
            new.append({
                **base, "split": split, "eval_episodes": int(s["episodes"]),
                **{f"{m}_{st}": s[f"{m}_{st}"] for m in METRICS + ("return",)
                   for st in ("mean", "std")},
                **provenance(cfg),
            })
        append_rows(args.out, new)
        curves_path = args.out.with_name(args.out.stem + "_curves.csv")
        with locked(curves_path.with_name(curves_path.name + ".lock")):
            old = [r for r in read_rows(curves_path)
                   if (r["agent"], r["task"], int(r["seed"])) != (agent, task, seed)]
            atomic_write_csv(curves_path, old + [
                {"agent": agent, "task": task, "seed": seed,
                 **{k: r.get(k, "") for k in CURVE_KEYS}} for r in curve
            ])
        t = summary["test"]
        print(f"{agent:17s} {task} seed {seed} @ {trained:,} frames: test success "
              f"{t['success_mean']:.3f} spl {t['spl_mean']:.3f} | train success (window) "
              f"{base['train_success_window']:.3f} | {train_s:.0f} s train, {eval_s:.0f} s eval",
              flush=True)
        with locked(args.out.with_name(args.out.name + ".lock")):
            write_report(args)


def milestones_done(rows: list[dict[str, str]], agent: str, task: str, seed: int) -> set[int]:
    """Milestones of a cell with a row for every split."""
    splits: dict[int, set[str]] = {}
    for r in rows:
        if (r["agent"], r["task"], int(r["seed"])) == (agent, task, seed):
            splits.setdefault(int(r["milestone"]), set()).add(r["split"])
    return {m for m, s in splits.items() if s >= set(SPLITS)}


def table(rows: list[dict[str, str]]) -> str:
    """Markdown: mean ± std over seeds per (split, task, agent) at each cell's last milestone
    reached by every seed of the group."""
    groups: dict[tuple[str, str, str], list[dict[str, str]]] = {}
    for r in rows:
        groups.setdefault((r["split"], r["task"], r["agent"]), []).append(r)
    lines = [
        "| split | task | agent | seeds | frames | train Success (window) | "
        + " | ".join(m.upper() if len(m) == 3 else m.capitalize() for m in METRICS) + " |",
        "|---|---|---|---|---|---|" + "---|" * len(METRICS),
    ]
    for key in sorted(groups, key=lambda g: (SPLITS.index(g[0]), g[1], agent_order(g[2]))):
        rs = groups[key]
        by_seed: dict[str, set[int]] = {}
        for r in rs:
            by_seed.setdefault(r["seed"], set()).add(int(r["milestone"]))
        common = set.intersection(*by_seed.values())
        if not common:
            continue
        ms = max(common)
        sel = [r for r in rs if int(r["milestone"]) == ms]
        cells = []
        for m in METRICS:
            v = np.array([float(r[f"{m}_mean"]) for r in sel])
            cells.append(f"{v.mean():.3f} ± {v.std():.3f}")
        tr = np.array([float(r["train_success_window"]) for r in sel])
        lines.append(
            f"| {key[0]} | {key[1]} | {agent_label(key[2])} | {len(sel)} | "
            f"{ms:,} | {tr.mean():.3f} ± {tr.std():.3f} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def describe(args: argparse.Namespace) -> str:
    return (
        f"MultiON baselines: PPO + GRU {args.hidden}, {args.num_envs} envs x {args.rollout_len} "
        f"steps, 2 epochs x 4 minibatches, lr {args.lr:g} constant, {args.size}x{args.size} "
        f"{args.layout_family} layouts ({args.n_train_layouts} train), m={args.m}, k={args.k}, "
        f"max_steps {args.max_steps}, {args.eval_episodes} eval episodes per split (sampled "
        "actions). Cells: mean ± std over seeds of the per-seed means, at the largest milestone "
        "every listed seed has reached; train Success (window) = training-episode Success over "
        f"the last {args.plateau_window:,} frames before the milestone."
    )


def write_report(args: argparse.Namespace) -> None:
    rows = read_rows(args.out)
    text = describe(args) + "\n\n" + table(rows) + "\n"
    if rows:
        text += (f"\ncommit {', '.join(sorted({r['commit'] for r in rows}))}, code_hash "
                 f"{rows[0]['code_hash']}\n")
    atomic_write_text(args.out.with_suffix(".md"), text)
    curves = read_rows(args.out.with_name(args.out.stem + "_curves.csv"))
    if curves:
        plot_curves(curves, args.out.with_name(args.out.stem + "_curves.png"))


def binned_curve(rows: list[dict[str, str]], edges: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin centres, the episode-weighted training Success of the rows in each bin (NaN where
    none) and whether every seed of the rows has a row in the bin."""
    bins = len(edges) - 1
    f = np.array([float(r["frames"]) for r in rows])
    n = np.array([float(r["episodes"] or 0) for r in rows])
    s = np.array([float(r["ep_success"]) if r["ep_success"] not in ("", "nan") else 0.0
                  for r in rows])
    b = np.clip(np.digitize(f, edges) - 1, 0, bins - 1)
    num = np.bincount(b, s * n, bins)
    den = np.bincount(b, n, bins)
    seed_of = np.array([r["seed"] for r in rows])
    reached = np.sum([np.bincount(b[seed_of == sd], minlength=bins) > 0
                      for sd in sorted(set(seed_of))], axis=0)
    y = np.where(den > 0, num / np.maximum(den, 1), np.nan)
    return 0.5 * (edges[1:] + edges[:-1]), y, (den > 0) & (reached == len(set(seed_of)))


def plot_curves(curves: list[dict[str, str]], path: Path, bins: int = 40) -> None:
    """Training-episode Success against frames, one panel per task, one line per agent
    (episode-weighted mean over seeds in each frame bin); solid where every seed of the agent has
    reached the bin, dashed beyond (a mean over fewer seeds)."""
    from tbro.report import pyplot, save_figure

    plt = pyplot()
    tasks = sorted({r["task"] for r in curves})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 3.6), squeeze=False)
    top = max(float(r["frames"]) for r in curves)
    edges = np.linspace(0, top, bins + 1)
    partial = False
    for ax, task in zip(axes[0], tasks, strict=True):
        for agent in sorted({r["agent"] for r in curves}, key=agent_order):
            rs = [r for r in curves if r["task"] == task and r["agent"] == agent]
            if not rs:
                continue
            x, y, full = binned_curve(rs, edges)
            ok = np.isfinite(y)
            seeds = sorted({r["seed"] for r in rs})
            last_full = int(np.flatnonzero(full).max()) if full.any() else -1
            line, = ax.plot(np.where(full, x, np.nan), np.where(full, y, np.nan),
                            label=f"{agent_label(agent)} ({len(seeds)} seed"
                                  f"{'s' * (len(seeds) > 1)})")
            part = ok & ~full
            if part.any():
                keep = part.copy()
                if last_full >= 0:
                    keep[last_full] = True  # join the dashed part to the solid one
                ax.plot(np.where(keep, x, np.nan), np.where(keep, y, np.nan), ls="--",
                        color=line.get_color())
                partial = True
        ax.set_title(task.upper().replace("MON", "-MON"))
        ax.set_xlabel("frames")
        ax.set_ylabel("training-episode Success")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=8)
    if partial:
        fig.text(0.5, 0.01, "dashed: frames only some seeds have reached yet", ha="center",
                 fontsize=8)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
    else:
        fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--agents", default="oracleegomap,oracleegomap_aux,oraclemap,nomap")
    p.add_argument("--tasks", default="smon,umon")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--milestones", default="500000,1000000,2000000")
    p.add_argument("--m", type=int, default=2)
    p.add_argument("--k", type=int, default=8)
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--size", type=int, default=17)
    p.add_argument("--n-train-layouts", type=int, default=20)
    p.add_argument("--layout-family", default="house", choices=("house", "rooms"))
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--crop-size", type=int, default=15)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--num-envs", type=int, default=PPOConfig.num_envs)
    p.add_argument("--rollout-len", type=int, default=PPOConfig.rollout_len)
    p.add_argument("--eval-episodes", type=int, default=500)
    p.add_argument("--plateau-window", type=int, default=100_000)
    p.add_argument("--plan-every", type=int, default=4,
                   help="NeuRO arms: plan every k steps (pi_net alone in between)")
    p.add_argument("--device", default="cpu", help="policy device: cpu, cuda, cuda:N or auto")
    p.add_argument("--out", type=Path, default=RESULTS / "nav_baselines.csv")
    p.add_argument("--table-only", action="store_true", help="rewrite the .md table and plot")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.table_only:
        write_report(args)
        print(args.out.with_suffix(".md").read_text())
        return
    for agent in args.agents.split(","):
        resolve_agent(agent, args.plan_every)  # refuse unknown agents before any training
    milestones = sorted(int(float(x)) for x in args.milestones.split(","))
    code = provenance()["code_hash"]
    other = {r["code_hash"] for r in read_rows(args.out)} - {code}
    if other:
        raise SystemExit(f"{args.out} holds rows of other code (code_hash {sorted(other)}, this "
                         f"is {code}): never mix code versions in one table; use a new --out")
    for seed in [int(s) for s in args.seeds.split(",")]:
        for task in args.tasks.split(","):
            for agent in args.agents.split(","):
                run_root = args.out.with_name(args.out.stem + "_run")
                claim = run_root / f"{agent}_{task}_seed{seed}.lock"
                with locked(claim, block=False) as mine:
                    if not mine:
                        print(f"skip {agent} {task} seed {seed} (another worker has it)",
                              flush=True)
                        continue
                    done = milestones_done(read_rows(args.out), agent, task, seed)
                    if set(milestones) <= done:
                        print(f"skip {agent} {task} seed {seed} (every milestone done)",
                              flush=True)
                        continue
                    run_cell(agent, task, seed, milestones, done, args)
    write_report(args)
    print(args.out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
