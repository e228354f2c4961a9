"""Has each baseline plateaued on its training layouts? Read off the committed learning curves
(no training).

Issue 11 asks for a frame budget "that reaches a plateau on the training layouts" and that it be
stated. Per run folder of ``nav_baselines.py`` and milestone M of ``--milestones`` the curve
has reached, this takes the training-episode Success over the last ``--window`` frames before
M and before 3M/4 (each episode-weighted, as the baselines'
"train Success (window)" column), and their difference, the *gain over the last quarter* of
the budget. Per (task, agent, M) it reports the seeds' gains, their mean with a 95 % t-interval
over seeds, and calls the budget a plateau when the mean gain is below ``--tol`` (a stated
rule, not a test: with three seeds the t-interval is wide). The window's binomial standard
error (mean over seeds) is shown beside it, for the noise of one window.

    python benchmarks/nav_plateau.py [--run benchmarks/results/nav_baselines_run] [--tol 0.03]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from nav_clip_scale import collect  # noqa: E402

from tbro.report import write_table  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
MILESTONES = (500_000, 1_000_000, 2_000_000, 4_000_000, 8_000_000, 16_000_000, 32_000_000)


def window_success(curve: pd.DataFrame, end: float, window: float) -> tuple[float, int]:
    """Episode-weighted training Success over the frames (end - window, end], and the episodes."""
    for col in ("frames", "episodes", "ep_success"):
        if col not in curve:
            raise ValueError(f"learning curve has no {col!r} column")
    frames = curve["frames"].to_numpy(float)
    n = curve["episodes"].to_numpy(float)
    s = curve["ep_success"].to_numpy(float)
    m = (frames > end - window) & (frames <= end) & (n > 0) & np.isfinite(s)
    if not m.any():
        return float("nan"), 0
    return float((s[m] * n[m]).sum() / n[m].sum()), int(n[m].sum())


def quarter_gains(curve: pd.DataFrame, milestones: tuple[int, ...] = MILESTONES,
                  window: float = 200_000) -> list[dict[str, float]]:
    """One row per milestone M the curve reached with M/4 >= ``window`` (shorter ones would make
    the two windows overlap): window Success before 3M/4 and before M, their difference (the
    gain over the last quarter) and the later window's binomial SE."""
    if window <= 0:
        raise ValueError(f"window must be positive, got {window}")
    last = float(curve["frames"].max()) if len(curve) else 0.0
    rows = []
    for end in (float(m) for m in milestones if m <= last and window <= m / 4):
        early, _ = window_success(curve, 0.75 * end, window)
        late, n_late = window_success(curve, end, window)
        se = float(np.sqrt(late * (1 - late) / n_late)) if n_late else float("nan")
        rows.append({"milestone": int(end), "success_3q": early, "success_end": late,
                     "gain": late - early, "episodes_end": n_late, "se_end": se})
    return rows


def summarise(per_seed: pd.DataFrame, tol: float) -> pd.DataFrame:
    """Per (task, agent, milestone): seeds, mean window Success, the mean gain with its 95 %
    t-interval over seeds (NaN with one seed) and whether the mean gain is below ``tol``."""
    out = []
    for (task, agent, ms), g in per_seed.groupby(["task", "agent", "milestone"], sort=True):
        gains = g.sort_values("seed")["gain"].to_numpy(float)
        mean = float(gains.mean())
        if len(gains) > 1:
            half = float(stats.t.ppf(0.975, len(gains) - 1) * gains.std(ddof=1)
                         / np.sqrt(len(gains)))
        else:
            half = float("nan")
        out.append({"task": task, "agent": agent, "milestone": int(ms),
                    "seeds": ",".join(str(s) for s in sorted(g["seed"])),
                    "success_3q": float(g["success_3q"].mean()),
                    "success_end": float(g["success_end"].mean()),
                    "gains": ", ".join(f"{x:+.3f}" for x in gains),
                    "gain": mean, "gain_lo": mean - half, "gain_hi": mean + half,
                    "se_end": float(g["se_end"].mean()), "plateau": bool(mean < tol)})
    return pd.DataFrame(out)


def markdown(summary: pd.DataFrame, tol: float, window: float) -> str:
    def f(v: float) -> str:
        return "—" if not np.isfinite(v) else f"{v:+.3f}"

    lines = [f"Training-layout plateau check (`python benchmarks/nav_plateau.py`, from the "
             f"committed learning curves): training-episode Success over the last "
             f"{window:,.0f} frames before 3M/4 and before M (each milestone M the runs "
             f"reached), mean over seeds; gain = the difference, per seed and mean [95 % t over "
             f"seeds]; plateau = mean gain < {tol:g}. SE = the later window's binomial standard "
             f"error (mean over seeds).", "",
             "| task | agent | M | seeds | Success before 3M/4 | Success before M | gain per seed "
             "| mean gain [t over seeds] | SE | plateau |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary.itertuples():
        lines.append(
            f"| {r.task} | {r.agent} | {r.milestone / 1e6:g}M | {r.seeds} | {r.success_3q:.3f} | "
            f"{r.success_end:.3f} | {r.gains} | {f(r.gain)} [{f(r.gain_lo)}, {f(r.gain_hi)}] | "
            f"{r.se_end:.3f} | {'yes' if r.plateau else 'no'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, default=RESULTS / "nav_baselines_run")
    p.add_argument("--milestones", default=",".join(str(m) for m in MILESTONES))
    p.add_argument("--window", type=float, default=200_000,
                   help="frames per Success window (at most a quarter of the milestone)")
    p.add_argument("--tol", type=float, default=0.03,
                   help="mean gain over the last quarter below which the budget is a plateau")
    p.add_argument("--out", type=Path, default=RESULTS / "nav_plateau")
    args = p.parse_args(argv)
    if args.tol <= 0:
        p.error(f"--tol must be positive, got {args.tol}")
    milestones = tuple(sorted(int(float(x)) for x in args.milestones.split(",")))
    per_seed = collect(args.run, lambda c: quarter_gains(c, milestones, args.window))
    summary = summarise(per_seed, args.tol)
    md = markdown(summary, args.tol, args.window)
    write_table(args.out, summary, md.rstrip("\n"))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
