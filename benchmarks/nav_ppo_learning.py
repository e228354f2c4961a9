"""Learning per frame, before and after the PPO speed-up: Success against frames, same setting.

``benchmarks/nav_ppo_speed.py`` measures frames per second of the two PPO setups; this script
checks that the faster one learns as much *per frame*. Each cell (setup, seed) trains
OracleEgoMap on one fixed setting with ``train_seed`` (the code path of ``tbro run navigation``)
and evaluates the final policy on the training layouts and on unseen test layouts:

- ``before``: 8 envs x 128 steps, 4 epochs x 2 minibatches, encoders with strides (2, 2, 1) /
  (1, 2, 2) — the setup of the first navigation baselines;
- ``after``: the defaults now, 16 envs x 64 steps, 2 epochs x 4 minibatches, strides (2, 2);
- ``after_4x2``: ``after`` with the update schedule of ``before`` (4 epochs x 2 minibatches);
- ``after_8x128``: ``after`` with the sequences of ``before`` (8 envs x 128 steps);
- ``after_oldenc``: ``after`` with the encoders of ``before`` (strides (2, 2, 1) / (1, 2, 2)).

The seed varies the network initialisation, the env episodes and the action sampling; both
setups see the same seeds. Cells are resumable (``nav_ppo_learning_run/<setup>_seed<S>/``
checkpoints at every chunk; a finished cell is skipped), rows carry commit, code and config
hash and versions, and the script refuses to add rows of other code to the CSV.

    python benchmarks/nav_ppo_learning.py                      # 2 setups x 3 seeds, 300k frames
    python benchmarks/nav_ppo_learning.py --table-only         # rewrite table + plot from CSV
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tbro.io import atomic_write_csv, atomic_write_text
from tbro.provenance import provenance
from tbro_domains.navigation.agents import PolicyConfig, PPOConfig
from tbro_domains.navigation.train import (
    METRICS,
    evaluate_splits,
    make_env_factory,
    train_seed,
)

RESULTS = Path(__file__).resolve().parent / "results"
AGENT = "oracleegomap"

SETUPS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    # name -> (PPOConfig overrides, PolicyConfig overrides)
    "before": (
        {"num_envs": 8, "rollout_len": 128, "epochs": 4, "num_minibatches": 2},
        {"visual_strides": (2, 2, 1), "map_strides": (1, 2, 2)},
    ),
    "after": ({}, {}),
    # isolating what costs the faster setup its learning per frame: the update schedule of
    # "before" (4 epochs x 2 minibatches of 512 frames) or its longer sequences (8 envs x 128)
    "after_4x2": ({"epochs": 4, "num_minibatches": 2}, {}),
    "after_8x128": ({"num_envs": 8, "rollout_len": 128}, {}),
    # ... or the cheaper encoders (strides (2, 2) instead of (2, 2, 1) / (1, 2, 2))
    "after_oldenc": ({}, {"visual_strides": (2, 2, 1), "map_strides": (1, 2, 2)}),
}


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def setting(args: argparse.Namespace) -> dict[str, Any]:
    """Everything fixed across cells (the config hash covers it plus the setup)."""
    return {
        "agent": AGENT, "task": args.task, "m": args.m, "k": args.k, "frames": args.frames,
        "size": args.size, "n_train_layouts": args.n_train_layouts,
        "layout_family": args.layout_family, "max_steps": args.max_steps, "lr": args.lr,
        "constant_lr": args.constant_lr, "eval_episodes": args.eval_episodes,
    }


def run_cell(setup: str, seed: int, args: argparse.Namespace) -> tuple[dict, list[dict]]:
    ppo_kw, pol_kw = SETUPS[setup]
    env_args = dict(
        m=args.m, k=args.k, max_steps=args.max_steps, crop_size=15,
        env_kwargs={"size": args.size, "n_train_layouts": args.n_train_layouts,
                    "layout_family": args.layout_family},
    )
    make_train = make_env_factory(AGENT, args.task, split="train", **env_args)
    ppo = PPOConfig(lr=args.lr, linear_decay=not args.constant_lr, **ppo_kw)
    pol = PolicyConfig(**pol_kw)
    cfg = {**setting(args), "setup": setup, "ppo": ppo_kw, "policy": pol_kw}
    run_dir = args.out.with_name(args.out.stem + "_run") / f"{setup}_seed{seed}"
    t0 = time.perf_counter()
    policy, curve = train_seed(AGENT, make_train, pol, ppo, args.frames, seed, run_dir=run_dir,
                               meta=cfg)
    train_s = time.perf_counter() - t0
    factories = {s: make_env_factory(AGENT, args.task, split=s, **env_args)
                 for s in ("train", "test")}
    _, summary = evaluate_splits(policy, factories, args.eval_episodes, seed=1000 + seed)
    row: dict[str, Any] = {"setup": setup, "seed": seed, "frames": curve[-1]["frames"],
                           "train_s": round(train_s, 1)}
    fps = [r["fps"] for r in curve]
    row["median_update_fps"] = round(float(np.median(fps)), 1)
    for split, s in summary.items():
        for k in METRICS:
            row[f"{split}_{k}"] = round(s[f"{k}_mean"], 4)
    row.update(provenance(cfg))
    keep = ("update", "frames", "episodes", "ep_success", "ep_progress", "ep_return", "fps")
    rows = [{"setup": setup, "seed": seed, **{k: r.get(k, float("nan")) for k in keep}}
            for r in curve]
    return row, rows


def curve_points(curves: list[dict[str, str]], name: str, edges: np.ndarray,
                 key: str = "setup") -> np.ndarray:
    """Per seed, the episode-weighted training Success in each frame bin of the cells whose
    ``key`` column is ``name``; (seeds, bins)."""
    mine = [r for r in curves if r[key] == name]
    seeds = sorted({int(r["seed"]) for r in mine})
    out = np.full((len(seeds), len(edges) - 1), np.nan)
    for i, s in enumerate(seeds):
        rs = [r for r in mine if int(r["seed"]) == s]
        f = np.array([float(r["frames"]) for r in rs])
        n = np.array([float(r["episodes"]) for r in rs])
        v = np.array([float(r["ep_success"]) if r["ep_success"] not in ("", "nan") else 0.0
                      for r in rs])
        b = np.digitize(f, edges[1:-1])
        for j in range(len(edges) - 1):
            w = n[b == j]
            if w.sum() > 0:
                out[i, j] = float((v[b == j] * w).sum() / w.sum())
    return out


def plot_curves(curves: list[dict[str, str]], names: Iterable[str], key: str, frames: int,
                bins: int, title: str, path: Path, band: bool = False) -> None:
    """Training-episode Success against frames, mean over seeds per name (``band``: the
    min-max over seeds shaded); written atomically to ``path``."""
    from tbro.report import pyplot, save_figure

    plt = pyplot()
    edges = np.linspace(0, frames, bins + 1)
    mid = 0.5 * (edges[1:] + edges[:-1])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name in names:
        pts = curve_points(curves, name, edges, key)
        if not len(pts):
            continue
        ax.plot(mid, np.nanmean(pts, axis=0), marker="o", ms=3, label=f"{name} ({len(pts)} seeds)")
        if band:
            ax.fill_between(mid, np.nanmin(pts, axis=0), np.nanmax(pts, axis=0), alpha=0.2)
    ax.set_xlabel("frames")
    ax.set_ylabel("training-episode Success")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)


def add_setting_args(p: argparse.ArgumentParser, *, frames: int, eval_episodes: int,
                     out: Path) -> None:
    """The options of the setting every cell trains on, shared by the pilot scripts."""
    p.add_argument("--seeds", default="0")
    p.add_argument("--task", default="smon")
    p.add_argument("--m", type=int, default=1)
    p.add_argument("--k", type=int, default=8)
    p.add_argument("--frames", type=int, default=frames)
    p.add_argument("--size", type=int, default=11)
    p.add_argument("--n-train-layouts", type=int, default=20)
    p.add_argument("--layout-family", default="house")
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--eval-episodes", type=int, default=eval_episodes)
    p.add_argument("--out", type=Path, default=out)
    p.add_argument("--table-only", action="store_true")


def run_cells(out: Path, key: str, names: Sequence[str], seeds: Sequence[int],
              run_cell: Callable[[str, int], tuple[dict, list[dict]]],
              describe: Callable[[dict], str], report: Callable[[], str]) -> None:
    """Train and evaluate every (name, seed) cell not yet in ``out``, seed by seed; append its
    row to ``out`` and its learning curve to ``<out stem>_curves.csv`` (both atomically) and
    rewrite the table after each. Refuses to add rows to a CSV holding rows of other code."""
    curves_path = out.with_name(out.stem + "_curves.csv")
    code = provenance()["code_hash"]
    for seed in seeds:
        for name in names:
            rows = read_rows(out)
            codes = {r["code_hash"] for r in rows}
            if codes - {code}:
                raise SystemExit(f"{out} holds rows of other code ({sorted(codes)}, this is "
                                 f"{code}): use a new --out")
            if any(r[key] == name and int(r["seed"]) == seed for r in rows):
                print(f"skip {name} seed {seed} (done)", flush=True)
                continue
            row, curve = run_cell(name, seed)
            atomic_write_csv(curves_path, read_rows(curves_path) + curve)
            atomic_write_csv(out, read_rows(out) + [row])
            print(f"{name} seed {seed}: {describe(row)}", flush=True)
            atomic_write_text(out.with_suffix(".md"), report())


def report(args: argparse.Namespace) -> str:
    rows = read_rows(args.out)
    curves = read_rows(args.out.with_name(args.out.stem + "_curves.csv"))
    lines = [
        "| setup | seeds | frames | median frames/s (wall, per update) | train Success | "
        "test Success | test SPL | test Progress | frames to 0.9 (per seed) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    edges = np.linspace(0, args.frames, 16)
    per: dict[str, dict[str, np.ndarray]] = {}
    for setup in SETUPS:
        rs = [r for r in rows if r["setup"] == setup]
        if not rs:
            continue
        col = {k: np.array([float(r[k]) for r in rs]) for k in rs[0] if k.endswith(
            ("_success", "_spl", "_progress", "_ppl")) or k == "median_update_fps"}
        per[setup] = col

        def ms(k: str, col: dict[str, np.ndarray] = col) -> str:
            return f"{col[k].mean():.3f} ± {col[k].std():.3f}"

        pts = curve_points(curves, setup, edges) if curves else np.zeros((0, 0))
        to90 = []
        for row in pts:  # the end of the first 20k-frame bin whose training Success is >= 0.9
            hit = np.flatnonzero(np.nan_to_num(row) >= 0.9)
            to90.append(f"{edges[hit[0] + 1] / 1e3:.0f}k" if hit.size else "never")
        lines.append(
            f"| {setup} | {len(rs)} | {int(float(rs[0]['frames'])):,} | "
            f"{col['median_update_fps'].mean():.0f} | {ms('train_success')} | "
            f"{ms('test_success')} | {ms('test_spl')} | {ms('test_progress')} | "
            f"{', '.join(to90)} |"
        )
    s = setting(args)
    text = (
        f"OracleEgoMap, {s['task']} m={s['m']} k={s['k']}, {s['size']}x{s['size']} "
        f"{s['layout_family']} layouts ({s['n_train_layouts']} train), {s['frames']:,} frames, "
        f"lr {s['lr']:g}{' constant' if s['constant_lr'] else ' decayed'}, max_steps "
        f"{s['max_steps']}, {s['eval_episodes']} eval episodes per split (sampled actions); "
        "mean ± std over seeds.\n\n" + "\n".join(lines) + "\n"
    )
    if rows:
        commits = sorted({r["commit"] for r in rows})
        text += f"\ncommit {', '.join(commits)}, code_hash {rows[0]['code_hash']}\n"
    if curves:
        plot_curves(curves, SETUPS, "setup", args.frames, 15,
                    "PPO before / after the speed-up (band: min-max over seeds)",
                    args.out.with_suffix(".png"), band=True)
    return text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--setups", default=",".join(SETUPS))
    add_setting_args(p, frames=300_000, eval_episodes=200, out=RESULTS / "nav_ppo_learning.csv")
    p.set_defaults(seeds="0,1,2")
    p.add_argument("--constant-lr", action=argparse.BooleanOptionalAction, default=True)
    args = p.parse_args()
    torch.set_num_threads(1)
    if not args.table_only:
        run_cells(
            args.out, "setup", args.setups.split(","), [int(s) for s in args.seeds.split(",")],
            lambda setup, seed: run_cell(setup, seed, args),
            lambda row: (f"train success {row['train_success']:.3f} test success "
                         f"{row['test_success']:.3f} ({row['train_s']} s, "
                         f"{row['median_update_fps']} frames/s)"),
            lambda: report(args),
        )
    text = report(args)
    atomic_write_text(args.out.with_suffix(".md"), text)
    print(text)


if __name__ == "__main__":
    main()
