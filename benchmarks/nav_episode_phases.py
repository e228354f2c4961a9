"""How each baseline's training episodes end, per frame window, read off the committed learning
curves (no training).

A MultiON episode ends at the step limit, when every goal is found, or at a FOUND press with
no goal in reach (S-MON: not the current goal) — a "wrong FOUND", at no cost. Per run folder of
``nav_baselines.py`` (or ``neuro_pilot.py``) and frame window this writes the training
episodes' mean goals found, steps and Success and the share ended by a wrong FOUND (the ended
episodes that were neither successes nor cut by the step limit), each weighted by the episodes
every update finished, beside the update means of the policy entropy and, for agents with
auxiliary heads, of their losses; then per agent the means over its seeds. It tells *where*
an agent stalls: finding no goal, or finding the first and then pressing FOUND wrongly. With
two goals (``--m 2``, the baselines' setting) goals found = P(≥ 1 found) + P(both), so the
share finding the first goal is goals found − Success and Success / that share is the share of
those that go on to find the second (written only for m = 2).

    python benchmarks/nav_episode_phases.py [--run benchmarks/results/nav_baselines_run]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from nav_clip_scale import collect  # noqa: E402

from tbro.report import write_table  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
#: frame windows (lo, hi]
WINDOWS = ((0, 100_000), (100_000, 300_000), (300_000, 500_000), (500_000, 1_000_000),
           (1_000_000, 1_500_000), (1_500_000, 2_000_000))
#: episode means (weighted by the episodes each update finished)
EPISODE = {"goals_found": "ep_goals_found", "steps": "ep_steps", "success": "ep_success",
           "terminated": "ep_terminated"}
#: update means (aux_* only where the agent has auxiliary heads)
UPDATE = ("entropy", "aux_seen", "aux_direction")


def phase_windows(curve: pd.DataFrame, windows: tuple[tuple[int, int], ...] = WINDOWS
                  ) -> list[dict[str, float]]:
    """Per window of one run's ``learning_curve.csv``: training episodes, their weighted means
    of ``EPISODE``, the wrong-FOUND share (terminated − success) and the update means of
    ``UPDATE`` (NaN where a column is absent)."""
    for col in ("frames", "episodes", *EPISODE.values()):
        if col not in curve:
            raise ValueError(f"learning curve has no {col!r} column")
    frames = curve["frames"].to_numpy(float)
    n = curve["episodes"].to_numpy(float)
    out = []
    for lo, hi in windows:
        m = (frames > lo) & (frames <= hi)
        if not m.any():
            continue
        w = n[m]
        row: dict[str, float] = {"lo": lo, "hi": hi, "updates": int(m.sum()),
                                 "episodes": int(w.sum())}
        for name, col in EPISODE.items():
            v = curve.loc[m, col].to_numpy(float)
            ok = (w > 0) & np.isfinite(v)
            row[name] = float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")
        row["wrong_found"] = row["terminated"] - row["success"]
        row["first_found"] = row["goals_found"] - row["success"]  # meaningful for m = 2 only
        for col in UPDATE:
            row[col] = float(curve.loc[m, col].mean()) if col in curve else float("nan")
        out.append(row)
    return out


def markdown(per_seed: pd.DataFrame, m: int = 2) -> str:
    two = m == 2
    cols = ["goals_found", "steps", "success", "wrong_found", "entropy", "aux_seen",
            "aux_direction"] + (["first_found"] if two else [])
    agg = (per_seed.groupby(["task", "agent", "lo", "hi"], sort=True)
           .agg(seeds=("seed", "nunique"), **{c: (c, "mean") for c in cols}).reset_index())
    lines = ["Training episodes per frame window: each seed's episode-weighted means (goals found "
             "per episode, steps, Success, the share ended by a wrong FOUND press) and update "
             "means (policy entropy, auxiliary losses), then the mean over seeds; from the "
             "committed learning curves (`python benchmarks/nav_episode_phases.py`).", "",
             "| task | agent | frames | seeds | goals found | steps | Success | wrong FOUND | "
             + ("first goal found | second given first | " if two else "")
             + "entropy | aux seen | aux direction |",
             "|---|---|---|---|" + "---|" * (9 if two else 7)]
    if two:
        lines[0] += (" With m = 2: first goal found = goals found − Success; second given first "
                     "= Success / first goal found (of the seed means).")

    def f(v: float, fmt: str) -> str:
        return "—" if not np.isfinite(v) else format(v, fmt)

    for r in agg.itertuples():
        lines.append(
            f"| {r.task} | {r.agent} | ({r.lo / 1e6:g}M, {r.hi / 1e6:g}M] | {r.seeds} | "
            f"{f(r.goals_found, '.3f')} | {f(r.steps, '.1f')} | {f(r.success, '.3f')} | "
            f"{f(r.wrong_found, '.3f')} | "
            + (f"{f(r.first_found, '.3f')} | "
               f"{f(r.success / r.first_found if r.first_found > 0 else np.nan, '.3f')} | "
               if two else "")
            + f"{f(r.entropy, '.3f')} | {f(r.aux_seen, '.3f')} | "
            f"{f(r.aux_direction, '.3f')} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, default=RESULTS / "nav_baselines_run")
    p.add_argument("--m", type=int, default=2, help="goals per episode the runs trained with")
    p.add_argument("--out", type=Path, default=RESULTS / "nav_episode_phases")
    args = p.parse_args(argv)
    per_seed = collect(args.run, phase_windows)
    if args.m != 2:
        per_seed = per_seed.drop(columns="first_found")
    md = markdown(per_seed, args.m)
    write_table(args.out, per_seed, md.rstrip("\n"))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
