"""Two storage benchmark tables of one commit, side by side: the same cells under two settings.

For an A/B of one setting (e.g. ``--set e2e_select_q=cal`` vs ``val_split``) run the same
benchmark command twice with different ``--out`` in one checkout, then

    python benchmarks/storage_compare_runs.py --a A.csv --b B.csv --method e2e --out OUT

pairs the ``--method`` rows of the two tables by (set, α, seed) and reports, per (set, α): the
coverage under A and B (mean over seeds, and the per-seed differences), and the per-day
difference of realised cost B − A (438 days × seeds, moving-block bootstrap CI, from the run
folders' loss files). Tables of different code versions are refused (a code change is not a
setting), as are tables whose pairs are missing.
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

from tbro.report import block_bootstrap_ci, loss_file, write_table  # noqa: E402

KEY = ["set", "alpha", "seed"]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--a", required=True, help="table A (its run folder <stem>_run beside it)")
    p.add_argument("--b", required=True, help="table B, the same cells under the other setting")
    p.add_argument("--method", default="e2e", help="the method whose rows to pair")
    p.add_argument("--label-a", default="A")
    p.add_argument("--label-b", default="B")
    p.add_argument("--out", required=True, help="output path without suffix (.md/.csv/.json)")
    return p.parse_args(argv)


def load(path: Path, method: str) -> pd.DataFrame:
    if not path.exists():
        raise SystemExit(f"{path} not found")
    rows = pd.read_csv(path)
    rows = rows[(rows["method"] == method) & (rows["failed"].astype(str).str.lower() != "true")]
    if rows.empty:
        raise SystemExit(f"{path} has no finished {method!r} rows")
    return rows


def compare(a_csv: Path, b_csv: Path, method: str) -> pd.DataFrame:
    """Per (set, α): coverage A / B, mean per-seed coverage difference, cost difference B − A."""
    a, b = load(a_csv, method), load(b_csv, method)
    hashes = set(a["code_hash"].astype(str)) | set(b["code_hash"].astype(str))
    if len(hashes) > 1:
        raise SystemExit(f"the tables hold rows of {len(hashes)} code versions "
                         f"({', '.join(sorted(hashes))}): compare settings at one commit")
    m = a.merge(b, on=KEY, suffixes=("_a", "_b"), how="outer", indicator=True)
    unpaired = m[m["_merge"] != "both"]
    if len(unpaired):
        cells = ", ".join(f"{r.set}/a{r.alpha}/seed{r.seed}" for r in unpaired.itertuples())
        raise SystemExit(f"cells in only one table: {cells}")
    run_a = a_csv.with_name(a_csv.stem + "_run")
    run_b = b_csv.with_name(b_csv.stem + "_run")
    out = []
    for (kind, alpha), g in m.groupby(["set", "alpha"], sort=True):
        cols = []
        for seed in sorted(g["seed"]):
            la = pd.read_csv(loss_file(run_a, method, kind, alpha, int(seed)))["loss"].to_numpy()
            lb = pd.read_csv(loss_file(run_b, method, kind, alpha, int(seed)))["loss"].to_numpy()
            if la.shape != lb.shape:
                raise SystemExit(f"{kind}/a{alpha}/seed{seed}: {len(la)} vs {len(lb)} days")
            cols.append(lb - la)
        d = np.stack(cols, axis=1)
        lo, hi = block_bootstrap_ci(d)
        dcov = (g["coverage_b"] - g["coverage_a"]).to_numpy()
        out.append({
            "set": kind, "alpha": float(alpha), "seeds": len(g),
            "coverage_a": g["coverage_a"].mean(), "coverage_b": g["coverage_b"].mean(),
            "coverage_diff": float(dcov.mean()), "coverage_diff_min": float(dcov.min()),
            "coverage_diff_max": float(dcov.max()), "seeds_b_covers_more": int((dcov > 0).sum()),
            "task_loss_a": g["task_loss_a"].mean(), "task_loss_b": g["task_loss_b"].mean(),
            "task_loss_diff": float(np.nanmean(d)), "ci_lo": lo, "ci_hi": hi,
            "b_better_on": float(np.nanmean(d < 0)), "days": d.shape[0],
            "commit": str(g["commit_a"].iloc[0])[:10],
        })
    return pd.DataFrame(out)


def markdown(t: pd.DataFrame, method: str, la: str, lb: str) -> str:
    lines = [f"`{method}` under {la} vs {lb}, paired by (set, α, seed); cost difference {lb} − {la} "
             "per test day (block bootstrap over days, 95 %); commit " + ", ".join(
                 sorted(set(t["commit"]))), "",
             f"| set | α | seeds | coverage {la} | coverage {lb} | {lb} − {la} coverage (min, max) "
             f"| seeds {lb} covers more | cost {la} | cost {lb} | {lb} − {la} $/day (95 % CI) "
             f"| {lb} better on |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in t.itertuples():
        lines.append(
            f"| {r.set} | {r.alpha:g} | {r.seeds} | {r.coverage_a:.3f} | {r.coverage_b:.3f} | "
            f"{r.coverage_diff:+.3f} ({r.coverage_diff_min:+.3f}, {r.coverage_diff_max:+.3f}) | "
            f"{r.seeds_b_covers_more}/{r.seeds} | {r.task_loss_a:.2f} | {r.task_loss_b:.2f} | "
            f"{r.task_loss_diff:+.2f} [{r.ci_lo:+.2f}, {r.ci_hi:+.2f}] | {r.b_better_on:.0%} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t = compare(Path(args.a), Path(args.b), args.method)
    md = markdown(t, args.method, args.label_a, args.label_b)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_table(out.with_suffix(".md"), t, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
