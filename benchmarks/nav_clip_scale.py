"""How much the global gradient clip shrank each baseline's PPO updates, read off the committed
learning curves (no training).

PPO clips the whole gradient to ``max_grad_norm`` (0.5), so an update whose pre-clip norm is g
is scaled by ``min(1, 0.5 / g)``. Auxiliary losses on the shared trunk raise g, and with it they
shrink the policy-gradient part of every update by the same factor. Per run folder of
``nav_baselines.py`` this writes, per frame window, the mean scale, the mean pre-clip norm and
the training-episode Success, and per agent the means over its seeds.

    python benchmarks/nav_clip_scale.py [--run benchmarks/results/nav_baselines_run]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tbro.report import write_table  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
#: frame windows (lo, hi]
WINDOWS = ((0, 100_000), (100_000, 500_000), (500_000, 1_000_000), (1_000_000, 2_000_000))


def clip_scale(grad_norm: np.ndarray, max_norm: float) -> np.ndarray:
    """The factor ``clip_grad_norm_`` applied: ``min(1, max_norm / g)`` (1 where g = 0)."""
    g = np.asarray(grad_norm, dtype=float)
    if max_norm <= 0:
        raise ValueError(f"max_norm must be positive, got {max_norm}")
    return np.where(g > max_norm, max_norm / np.where(g > max_norm, g, 1.0), 1.0)


def cell_windows(curve: pd.DataFrame, max_norm: float,
                 windows: tuple[tuple[int, int], ...] = WINDOWS) -> list[dict[str, float]]:
    """Per window of one run's ``learning_curve.csv``: updates, mean scale, mean pre-clip norm,
    mean training-episode Success (over updates that finished episodes)."""
    for col in ("frames", "grad_norm"):
        if col not in curve:
            raise ValueError(f"learning curve has no {col!r} column")
    frames = curve["frames"].to_numpy(float)
    scale = clip_scale(curve["grad_norm"].to_numpy(float), max_norm)
    out = []
    for lo, hi in windows:
        m = (frames > lo) & (frames <= hi)
        if not m.any():
            continue
        succ = curve.loc[m, "ep_success"] if "ep_success" in curve else pd.Series(dtype=float)
        out.append({"lo": lo, "hi": hi, "updates": int(m.sum()), "scale": float(scale[m].mean()),
                    "grad_norm": float(curve.loc[m, "grad_norm"].mean()),
                    "train_success": float(succ.mean()) if succ.notna().any() else float("nan")})
    return out


def collect(run: Path, windows_of: Callable[[pd.DataFrame], list[dict[str, float]]]
            ) -> pd.DataFrame:
    """``windows_of(learning_curve)`` for every run folder under ``run``, one row per window,
    labelled by agent, task and seed (read off the folder's name)."""
    if not run.is_dir():
        raise SystemExit(f"no learning_curve.csv under {run}: not a folder")
    rows = []
    for cell in sorted(p for p in run.iterdir() if (p / "learning_curve.csv").exists()):
        # nav_baselines.py: <agent>_<task>_seed<S>; neuro_pilot.py: <arm>_seed<S>
        label, _, seed = cell.name.rpartition("_seed")
        agent, _, task = label.rpartition("_")
        if task not in ("smon", "umon"):
            agent, task = label, ""
        for w in windows_of(pd.read_csv(cell / "learning_curve.csv")):
            rows.append({"agent": agent, "task": task, "seed": int(seed), **w})
    if not rows:
        raise SystemExit(f"no learning_curve.csv under {run}")
    return pd.DataFrame(rows)


def markdown(per_seed: pd.DataFrame, max_norm: float) -> str:
    agg = (per_seed.groupby(["task", "agent", "lo", "hi"], sort=True)
           .agg(seeds=("seed", "nunique"), scale=("scale", "mean"), grad_norm=("grad_norm", "mean"),
                train_success=("train_success", "mean")).reset_index())
    lines = [f"Global gradient clip (max_grad_norm {max_norm}): mean update scale min(1, "
             f"{max_norm} / pre-clip norm) per frame window: each seed's mean over its updates there, "
             "then the mean over seeds (likewise the pre-clip norm and the training-episode "
             "Success); "
             "from the committed learning curves (`python benchmarks/nav_clip_scale.py`).", "",
             "| task | agent | frames | seeds (with updates there) | scale | pre-clip norm | "
             "train Success |", "|---|---|---|---|---|---|---|"]
    for r in agg.itertuples():
        lines.append(f"| {r.task} | {r.agent} | ({r.lo / 1e6:g}M, {r.hi / 1e6:g}M] | {r.seeds} | "
                     f"{r.scale:.3f} | {r.grad_norm:.2f} | {r.train_success:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, default=RESULTS / "nav_baselines_run")
    p.add_argument("--max-grad-norm", type=float, default=0.5,
                   help="the clip the runs trained with (PPOConfig.max_grad_norm)")
    p.add_argument("--out", type=Path, default=RESULTS / "nav_clip_scale")
    args = p.parse_args(argv)
    per_seed = collect(args.run, lambda curve: cell_windows(curve, args.max_grad_norm))
    md = markdown(per_seed, args.max_grad_norm)
    write_table(args.out, per_seed, md.rstrip("\n"))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
