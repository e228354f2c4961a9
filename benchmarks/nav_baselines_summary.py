"""Where each navigation baseline stands: one table from the committed result files (no training).

``nav_baselines.md`` lists every (split, task, agent) at its last common milestone,
``nav_plateau.md`` every milestone's last-quarter gain, and ``nav_paired_*.md`` one pairing per
file. This joins them into the two tables a reader wants first:

1. per (task, agent), at the largest milestone that every seed of ``--seeds`` has reached: the
   training-window, test and held-out-family Success and the test SPL (mean ± std over seeds,
   ddof 0, as ``nav_baselines.md``), the last-quarter gain there (``nav_plateau.py``'s rule) and
   the plateau status. A budget M is a plateau when the rule holds at M *and at the next
   milestone* (a slow stretch is not a plateau: at 1M the rule held for two S-MON agents that
   rose again by 2M); "rule met, unconfirmed" when it holds at the last milestone run only.
2. per (task, B), B − OracleEgoMap paired per evaluation episode at the largest milestone with a
   ``nav_paired_<B>_vs_oracleegomap_<task>[_<N>m].json`` (no suffix = 2M): test Success per seed,
   pooled with its bootstrap interval over episodes, the t-interval over seeds, and the same for
   test SPL and family Success.

Those are m = 2 (``nav_baselines.csv``). Where ``nav_baselines_m1.csv`` / ``_m3.csv`` exist (the
same benchmark with ``--m 1`` / ``--m 3 --out ...``), table 1 follows for that m too, its gains from
``nav_plateau_m<m>.json`` (``python benchmarks/nav_plateau.py --run
benchmarks/results/nav_baselines_m<m>_run --out benchmarks/results/nav_plateau_m<m>``).

    python benchmarks/nav_baselines_summary.py [--results benchmarks/results] [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tbro.report import atomic_write_json, atomic_write_text  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
LABEL = {"nomap": "NoMap", "oraclemap": "OracleMap", "oracleegomap": "OracleEgoMap",
         "oracleegomap_aux": "OracleEgoMap+aux"}
TASK = {"smon": "S-MON", "umon": "U-MON"}
PAIRED = re.compile(r"^nav_paired_(?P<b>.+)_vs_(?P<a>oracleegomap)_(?P<task>smon|umon)"
                    r"(?:_(?P<m>\d+)m)?\.json$")


def frames_label(m: int) -> str:
    return f"{m / 1e6:g}M"


def plateau_status(gains: pd.DataFrame) -> tuple[str, float, float, float]:
    """Status of one (task, agent) from its nav_plateau rows (all with the full seed set), and
    the last milestone's gain with its t-interval. ``gains`` needs milestone, gain, gain_lo,
    gain_hi, plateau."""
    if gains.empty:
        return "—", float("nan"), float("nan"), float("nan")
    g = gains.sort_values("milestone")
    ms = g["milestone"].tolist()
    ok = dict(zip(ms, g["plateau"].astype(bool), strict=True))
    last = g.iloc[-1]
    for a, b in zip(ms[:-1], ms[1:], strict=True):
        if ok[a] and ok[b] and b == 2 * a:
            status = f"yes, from {frames_label(a)} (held at {frames_label(b)})"
            break
    else:
        status = (f"rule met at {frames_label(ms[-1])}, unconfirmed" if ok[ms[-1]] else "no")
    return status, float(last["gain"]), float(last["gain_lo"]), float(last["gain_hi"])


def _ordered(records: list[dict[str, Any]]) -> pd.DataFrame:
    """The records as a frame sorted by task, then agent in LABEL's order."""
    df = pd.DataFrame(records)
    if df.empty:
        return df
    order = {a: i for i, a in enumerate(LABEL)}
    return df.sort_values(["task", "agent"], key=lambda s: s.map(order) if s.name == "agent"
                          else s).reset_index(drop=True)


def standing(rows: pd.DataFrame, plateau: pd.DataFrame, seeds: list[int]) -> pd.DataFrame:
    """Table 1: one row per (task, agent) that has every seed of ``seeds`` at some milestone."""
    out = []
    want = ",".join(str(s) for s in seeds)
    for (task, agent), g in rows.groupby(["task", "agent"], sort=False):
        if agent not in LABEL:
            continue
        by_seed = {s: set(g.loc[g["seed"] == s, "milestone"]) for s in seeds}
        common = set.intersection(*by_seed.values()) if by_seed else set()
        if not common:
            continue
        ms = max(common)
        sel = g[(g["milestone"] == ms) & g["seed"].isin(seeds)]

        pl = plateau[(plateau["task"] == task) & (plateau["agent"] == agent)
                     & (plateau["seeds"] == want) & (plateau["milestone"] <= ms)]
        # a status only from plateau rows that reach this milestone
        if pl.empty or int(pl["milestone"].max()) != ms:
            status, gain, lo, hi = "—", float("nan"), float("nan"), float("nan")
        else:
            status, gain, lo, hi = plateau_status(pl)
        rec = {"task": task, "agent": agent, "milestone": int(ms), "seeds": want}
        for name, split, col in (("train", "test", "train_success_window"),
                                 ("test_success", "test", "success_mean"),
                                 ("family_success", "test_family", "success_mean"),
                                 ("test_spl", "test", "spl_mean")):
            v = sel.loc[sel["split"] == split].sort_values("seed")[col].to_numpy(float)
            if len(v) != len(seeds):
                raise ValueError(f"{task}/{agent} at {ms}: {len(v)} {split} rows for seeds {want}")
            rec[name], rec[name + "_std"] = float(v.mean()), float(v.std())
        rec.update(gain=gain, gain_lo=lo, gain_hi=hi, plateau=status,
                   **{k: ",".join(sorted(set(sel[k].astype(str))))
                      for k in ("commit", "code_hash", "config_hash") if k in sel})
        out.append(rec)
    return _ordered(out)


def paired(results: Path) -> pd.DataFrame:
    """Table 2: per (task, B) the pairing against OracleEgoMap at its largest milestone."""
    found: dict[tuple[str, str], tuple[int, Path]] = {}
    for p in sorted(results.glob("nav_paired_*_vs_oracleegomap_*.json")):
        m = PAIRED.match(p.name)
        if not m or m["b"] not in LABEL:
            continue
        ms = int(m["m"]) * 1_000_000 if m["m"] else 2_000_000
        key = (m["task"], m["b"])
        if key not in found or ms > found[key][0]:
            found[key] = (ms, p)
    out = []
    for (task, b), (ms, p) in found.items():
        data = json.loads(p.read_text(encoding="utf-8"))
        cell = {(r["split"], r["metric"]): r for r in data["rows"]}
        rec = {"task": task, "agent": b, "milestone": ms, "file": p.with_suffix(".md").name,
               **{k: data.get(k, "") for k in ("commit", "code_hash", "config_hash")}}
        for name, split, metric in (("test_success", "test", "success"),
                                    ("test_spl", "test", "spl"),
                                    ("family_success", "test_family", "success")):
            r = cell[(split, metric)]
            rec[name + "_per_seed"] = ", ".join(f"{x:+.3f}" for x in r["per_seed"])
            for k in ("mean", "ci_lo", "ci_hi", "t_lo", "t_hi"):
                rec[f"{name}_{k}"] = float(r[k])
        out.append(rec)
    return _ordered(out)


def _pm(mean: float, std: float) -> str:
    return f"{mean:.3f} ± {std:.3f}"


def _signed(x: float) -> str:
    return "—" if not np.isfinite(x) else f"{x:+.3f}".replace("-", "−")


def _cis(r: Any, name: str) -> str:
    """'mean [bootstrap lo, hi] | [t lo, t hi]' of one paired metric of a table-2 row."""
    v = {k: getattr(r, f"{name}_{k}") for k in ("mean", "ci_lo", "ci_hi", "t_lo", "t_hi")}
    return (f"{_signed(v['mean'])} [{_signed(v['ci_lo'])}, {_signed(v['ci_hi'])}] | "
            f"[{_signed(v['t_lo'])}, {_signed(v['t_hi'])}]")


OTHER_M = (1, 3)  # m = 2 is nav_baselines.csv; these are nav_baselines_m<m>.csv
PLATEAU_COLUMNS = ["task", "agent", "milestone", "seeds", "gain", "gain_lo", "gain_hi", "plateau"]
STANDING_HEADER = ["| task | agent | frames | train Success (last 100k frames) | test Success "
                   "| family Success | test SPL | last-quarter gain [t over seeds] | plateau |",
                   "|---|---|---|---|---|---|---|---|---|"]


def _standing_rows(table1: pd.DataFrame) -> list[str]:
    return [f"| {TASK[r.task]} | {LABEL[r.agent]} | {frames_label(r.milestone)} | "
            f"{_pm(r.train, r.train_std)} | {_pm(r.test_success, r.test_success_std)} | "
            f"{_pm(r.family_success, r.family_success_std)} | {_pm(r.test_spl, r.test_spl_std)} | "
            f"{_signed(r.gain)} [{_signed(r.gain_lo)}, {_signed(r.gain_hi)}] | {r.plateau} |"
            for r in table1.itertuples()]


def markdown(table1: pd.DataFrame, table2: pd.DataFrame, seeds: list[int],
             other_m: dict[int, pd.DataFrame] | None = None) -> str:
    """The two tables (m = 2), then table 1 for each m of ``other_m`` that has rows."""
    lines = [f"Where each baseline stands (`python benchmarks/nav_baselines_summary.py`, from "
             f"`nav_baselines.csv`, `nav_plateau.json` and `nav_paired_*.json`; seeds "
             f"{', '.join(map(str, seeds))}; mean ± std over seeds of the per-seed means at the "
             "largest milestone every seed has reached; train Success = training-episode Success over "
             "the last 100k frames before M (the CSV's `train_success_window`, "
             "`nav_baselines.py`'s default `--plateau-window`); gain = training-episode Success over the "
             "200k frames before M minus before 3M/4, mean [95 % t over seeds]; plateau = gain "
             "< 0.03 at M and at 2M):", "", *STANDING_HEADER, *_standing_rows(table1)]
    lines += ["", "Paired per evaluation episode against OracleEgoMap (same seed, same 500 + 500 "
              "episodes; `python benchmarks/nav_paired.py --a oracleegomap --b B --task T "
              "--milestone M`), B − OracleEgoMap at the largest milestone paired: pooled over "
              "seeds [95 % bootstrap over episodes] and [95 % t over the three training seeds]:",
              "",
              "| task | B | frames | test Success per seed | test Success pooled [bootstrap] "
              "| [t over seeds] | test SPL pooled [bootstrap] | [t over seeds] "
              "| family Success pooled [bootstrap] | [t over seeds] |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table2.itertuples():
        lines.append(
            f"| {TASK[r.task]} | {LABEL[r.agent]} | {frames_label(r.milestone)} | "
            f"{r.test_success_per_seed.replace('-', '−')} | {_cis(r, 'test_success')} | "
            f"{_cis(r, 'test_spl')} | {_cis(r, 'family_success')} |")
    tables = [table1, table2]
    for m, t in sorted((other_m or {}).items()):
        if t.empty:
            continue
        tables.append(t)
        lines += ["", f"With m = {m} goal{'s' if m > 1 else ''} (`nav_baselines_m{m}.csv`, gains "
                  f"from `nav_plateau_m{m}.json`; same columns and rule"
                  + ("; with one goal S-MON and U-MON are the same task" if m == 1 else "")
                  + "):", "", *STANDING_HEADER, *_standing_rows(t)]

    def ids(key: str) -> str:
        return ", ".join(sorted(set().union(*(set(t.get(key, pd.Series(dtype=str)))
                                              for t in tables))))

    lines += ["", f"Rows from commit {ids('commit')}, code_hash {ids('code_hash')}; each row's "
              "config_hash is in the .json."]
    return "\n".join(lines) + "\n"


def standing_at_m(results: Path, m: int, seeds: list[int]) -> pd.DataFrame:
    """Table 1 from ``nav_baselines_m<m>.csv`` and (when written) ``nav_plateau_m<m>.json``."""
    rows = pd.read_csv(results / f"nav_baselines_m{m}.csv")
    path = results / f"nav_plateau_m{m}.json"
    plateau = (pd.DataFrame(json.loads(path.read_text("utf-8"))) if path.exists()
               else pd.DataFrame(columns=PLATEAU_COLUMNS))
    return standing(rows, plateau, seeds)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", type=Path, default=RESULTS)
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--out", type=Path, default=None,
                   help="output stem (default <results>/nav_baselines_summary)")
    args = p.parse_args(argv)
    try:
        seeds = sorted(int(s) for s in args.seeds.split(","))
    except ValueError:
        p.error(f"--seeds must be comma-separated integers, got {args.seeds!r}")
    for name in ("nav_baselines.csv", "nav_plateau.json"):
        if not (args.results / name).exists():
            p.error(f"--results {args.results} has no {name}")
    rows = pd.read_csv(args.results / "nav_baselines.csv")
    plateau = pd.DataFrame(json.loads((args.results / "nav_plateau.json").read_text("utf-8")))
    t1, t2 = standing(rows, plateau, seeds), paired(args.results)
    other = {m: standing_at_m(args.results, m, seeds) for m in OTHER_M
             if (args.results / f"nav_baselines_m{m}.csv").exists()}
    md = markdown(t1, t2, seeds, other)
    out = args.out or args.results / "nav_baselines_summary"
    atomic_write_text(out.with_suffix(".md"), md)
    atomic_write_json(out.with_suffix(".json"), {
        "standing": t1.to_dict("records"), "paired": t2.to_dict("records"),
        **{f"standing_m{m}": t.to_dict("records") for m, t in other.items()}})
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
