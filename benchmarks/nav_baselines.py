"""MultiON baselines on unseen test layouts: NoMap, OracleMap, OracleEgoMap, OracleEgoMap+aux.

Each (agent, task, seed) cell trains PPO + GRU for a fixed frame budget on the training layouts,
then evaluates on the ``test`` and ``test_family`` splits (Success / Progress / SPL / PPL). A cell
is appended to ``benchmarks/results/nav_baselines.csv`` as soon as it finishes and skipped on a
rerun, so the sweep is resumable; ``nav_baselines.md`` (mean ± std over seeds) is rewritten after
every cell. Same seed → same numbers.

Fixed setup (the defaults below): 65,536 frames per cell (64 PPO updates of 8 envs x 128 steps,
4 epochs x 2 minibatches, GRU 128), 11x11-cell houses (20 training layouts), m = 2 of k = 8
objects, 200-step limit, 100 evaluation episodes per split. Because the budget is only 64 updates
(MultiON trains for ~300k), the learning rate is 1e-3 without linear decay instead of MultiON's
2.5e-4 decayed to 0: at 2.5e-4 the return did not move within 32 updates in a probe.

    python benchmarks/nav_baselines.py                 # the full table (about 1 h of one core)
    python benchmarks/nav_baselines.py --table-only    # print the table from the CSV
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tbro_domains.navigation.agents import PolicyConfig, PPOConfig
from tbro_domains.navigation.train import (
    METRICS,
    evaluate_splits,
    make_env_factory,
    train_seed,
)

RESULTS = Path(__file__).resolve().parent / "results"
AGENT_NAMES = {
    "nomap": "NoMap",
    "oraclemap": "OracleMap",
    "oracleegomap": "OracleEgoMap",
    "oracleegomap_aux": "OracleEgoMap+aux",
}
SPLITS = ("test", "test_family")
CURVE_KEYS = ("update", "frames", "episodes", "ep_return", "ep_success", "ep_progress", "fps")


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def append_rows(path: Path, new: list[dict[str, Any]]) -> None:
    """Append rows, rewriting the file atomically (a crash never leaves half a cell)."""
    from tbro.io import atomic_write_csv

    atomic_write_csv(path, read_rows(path) + new)


def done_cells(rows: list[dict[str, str]]) -> set[tuple[str, str, int]]:
    have: dict[tuple[str, str, int], set[str]] = {}
    for r in rows:
        have.setdefault((r["agent"], r["task"], int(r["seed"])), set()).add(r["split"])
    return {c for c, s in have.items() if set(SPLITS) <= s}


def table(rows: list[dict[str, str]]) -> str:
    """Markdown table: mean ± std over seeds of each metric, per (split, task, agent)."""
    groups: dict[tuple[str, str, str], list[dict[str, str]]] = {}
    for r in rows:
        groups.setdefault((r["split"], r["task"], r["agent"]), []).append(r)
    order = list(AGENT_NAMES)
    lines = [
        "| split | task | agent | seeds | frames | "
        + " | ".join(m.upper() if len(m) == 3 else m.capitalize() for m in METRICS)
        + " |",
        "|---|---|---|---|---|" + "---|" * len(METRICS),
    ]
    for split, task, agent in sorted(
        groups, key=lambda g: (SPLITS.index(g[0]), g[1], order.index(g[2]))
    ):
        rs = groups[(split, task, agent)]
        cells = []
        for m in METRICS:
            v = np.array([float(r[f"{m}_mean"]) for r in rs])
            cells.append(f"{v.mean():.3f} ± {v.std():.3f}")
        frames = ",".join(sorted({r["frames"] for r in rs}))
        name = AGENT_NAMES.get(agent, agent)
        lines.append(
            f"| {split} | {task} | {name} | {len(rs)} | {frames} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def setup(args: argparse.Namespace) -> str:
    return (
        f"MultiON baselines: {args.frames:,} frames per cell, {args.num_envs} envs x "
        f"{args.rollout_len} steps, lr {args.lr:g}"
        f"{' constant' if args.constant_lr else ' linearly decayed'}, GRU {args.hidden}, "
        f"{args.size}x{args.size} houses ({args.n_train_layouts} train layouts), m={args.m}, "
        f"k={args.k}, max_steps {args.max_steps}, {args.eval_episodes} eval episodes per split "
        "(sampled actions). Cells: mean ± std over seeds of the per-seed means."
    )


def run_cell(agent: str, task: str, seed: int, args: argparse.Namespace) -> tuple[list, list]:
    env_args = dict(
        m=args.m,
        k=args.k,
        max_steps=args.max_steps,
        crop_size=args.crop_size,
        env_kwargs={"size": args.size, "n_train_layouts": args.n_train_layouts,
                    "layout_family": args.layout_family},
    )
    make_train = make_env_factory(agent, task, split="train", **env_args)
    ppo = PPOConfig(
        num_envs=args.num_envs,
        rollout_len=args.rollout_len,
        lr=args.lr,
        linear_decay=not args.constant_lr,
    )
    t0 = time.perf_counter()
    policy, rows = train_seed(
        agent, make_train, PolicyConfig(hidden=args.hidden), ppo, args.frames, seed
    )
    train_s = time.perf_counter() - t0
    factories = {s: make_env_factory(agent, task, split=s, **env_args) for s in SPLITS}
    t1 = time.perf_counter()
    _, summary = evaluate_splits(policy, factories, args.eval_episodes, seed=1000 + seed)
    eval_s = time.perf_counter() - t1
    tail = rows[-8:]
    train_ret = float(np.nanmean([r.get("ep_return", np.nan) for r in tail]))
    train_succ = float(np.nanmean([r.get("ep_success", np.nan) for r in tail]))
    out = []
    for split in SPLITS:
        s = summary[split]
        out.append(
            {
                "agent": agent,
                "task": task,
                "m": args.m,
                "k": args.k,
                "seed": seed,
                "split": split,
                "frames": rows[-1]["frames"],
                "max_steps": args.max_steps,
                "size": args.size,
                "lr": args.lr,
                "eval_episodes": int(s["episodes"]),
                **{
                    f"{m}_{st}": s[f"{m}_{st}"]
                    for m in METRICS + ("return",)
                    for st in ("mean", "std")
                },
                "train_return_last8": train_ret,
                "train_success_last8": train_succ,
                "train_seconds": round(train_s, 1),
                "eval_seconds": round(eval_s, 1),
                "train_fps": round(rows[-1]["frames"] / train_s, 1),
            }
        )
    curve = [
        {"agent": agent, "task": task, "seed": seed, **{k: r.get(k, "") for k in CURVE_KEYS}}
        for r in rows
    ]
    return out, curve


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--agents", default=",".join(AGENT_NAMES))
    p.add_argument("--tasks", default="smon,umon")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--frames", type=int, default=65_536)
    p.add_argument("--m", type=int, default=2)
    p.add_argument("--k", type=int, default=8)
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--size", type=int, default=11, help="house size in cells (env default 17)")
    p.add_argument("--n-train-layouts", type=int, default=20)
    p.add_argument(
        "--layout-family", default="rooms", choices=("house", "rooms"),
        help="train/val/test layout generator (committed 11x11 results: 'rooms'; env default 'house')",
    )
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument(
        "--constant-lr",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="no linear lr / clip decay (the budget is only 64 updates)",
    )
    p.add_argument("--crop-size", type=int, default=15)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--rollout-len", type=int, default=128)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--out", type=Path, default=RESULTS / "nav_baselines.csv")
    p.add_argument("--table-only", action="store_true", help="rewrite the .md table and print it")
    p.add_argument(
        "--skip-from",
        default="",
        help="comma-separated CSVs of cells done elsewhere (a parallel worker), skipped here",
    )
    p.add_argument(
        "--merge",
        default="",
        help="comma-separated worker CSVs (and their _curves) "
        "whose cells are appended to --out, then the table is rewritten",
    )
    args = p.parse_args()
    torch.set_num_threads(1)
    out: Path = args.out
    md = out.with_suffix(".md")
    curves = out.with_name(out.stem + "_curves.csv")
    from tbro.io import atomic_write_text

    if args.merge:
        have = done_cells(read_rows(out))
        for other in [Path(x) for x in args.merge.split(",")]:
            rows = [
                r for r in read_rows(other) if (r["agent"], r["task"], int(r["seed"])) not in have
            ]
            cells = {(r["agent"], r["task"], int(r["seed"])) for r in rows}
            oc = other.with_name(other.stem + "_curves.csv")
            append_rows(out, rows)
            append_rows(
                curves,
                [r for r in read_rows(oc) if (r["agent"], r["task"], int(r["seed"])) in cells],
            )
            have |= cells
    if args.table_only or args.merge:
        text = setup(args) + "\n\n" + table(read_rows(out))
        atomic_write_text(md, text + "\n")
        print(text)
        return
    elsewhere: set[tuple[str, str, int]] = set()
    for other in [Path(x) for x in args.skip_from.split(",") if x]:
        elsewhere |= done_cells(read_rows(other))

    for seed in [int(s) for s in args.seeds.split(",")]:
        for task in args.tasks.split(","):
            for agent in args.agents.split(","):
                if (agent, task, seed) in done_cells(read_rows(out)) | elsewhere:
                    print(f"skip {agent} {task} seed {seed} (already in {out.name})", flush=True)
                    continue
                t0 = time.perf_counter()
                rows, curve = run_cell(agent, task, seed, args)
                append_rows(curves, curve)
                append_rows(out, rows)
                atomic_write_text(md, setup(args) + "\n\n" + table(read_rows(out)) + "\n")
                r = rows[0]
                print(
                    f"{agent:17s} {task} seed {seed}: test success {r['success_mean']:.3f} "
                    f"progress {r['progress_mean']:.3f} spl {r['spl_mean']:.3f} "
                    f"ppl {r['ppl_mean']:.3f} ({time.perf_counter() - t0:.0f} s, "
                    f"{r['train_fps']} fps)",
                    flush=True,
                )
    print(table(read_rows(out)))


if __name__ == "__main__":
    main()
