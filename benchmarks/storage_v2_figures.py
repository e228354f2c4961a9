"""Storage v2 overview: task loss and coverage against α, per set, every method, one figure each.

Reads finished storage benchmark tables (one per set kind, each with its ``<stem>_online.csv``
from ``storage_online_recalibration.py`` when there is one) and draws, one panel per set, the
realised cost and the test coverage (mean ± std over seeds) against α for perfect foresight,
the nominal dispatch, ETO and E2E, split conformal (solid) vs online recalibration (dotted).
Nothing is recomputed: the numbers are the rows' own. Each panel comes from one code version —
a table whose rows carry more than one ``code_hash`` is refused — and names its commit; panels
of different sets may come from different commits (the tables were run from different frozen
checkouts), which the titles say, so compare methods within a panel, not numbers across panels.

A second table, ``<prefix>_protocol.md``, checks the tables against the issue's protocol (10
seeds at α = 0.1, 5 at 0.01 / 0.05 / 0.2, every method) and lists the cells still to run. A
third, ``<prefix>_statement.md``, states per set and α what the issue asks the README to state:
E2E − ETO, E2E − nominal and online-recalibrated E2E − nominal (paired per test day, the
benchmark's block-bootstrap intervals from each table's ``_paired_vs_*.csv`` /
``_online_paired.csv``), and whether coverage holds under the shift with split conformal and
with online recalibration (holds = mean coverage at least 1 − α − ``COVERAGE_TOL``).

    python benchmarks/storage_v2_figures.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tbro.report import pyplot, save_figure, write_table  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
DEFAULT_TABLES = {
    "box_add": RESULTS / "storage_e2e_selected_box_add.csv",
    "box_cqr": RESULTS / "storage_e2e_selected_box_cqr_v2.csv",
    "picnn": RESULTS / "storage_e2e_selected_picnn.csv",
    "ellipsoid": RESULTS / "storage_e2e_selected_ellipsoid.csv",
    # the PICNN width and ε chosen on validation (storage_picnn_selection.md): hidden 64, ε 0.002
    "picnn64": RESULTS / "storage_v2_picnn64.csv",
}
#: table labels that are not a set kind themselves: label -> the rows' ``set``
SET_OF = {"picnn64": "picnn"}
#: tables the protocol no longer requires, and the table that replaced each: the old PICNN
#: default (hidden 16, ε 0.05) gave way to the width and ε chosen on validation; its finished
#: α stay in the overview and the statement, the α it never reached are not owed
SUPERSEDED = {"picnn": "picnn64"}
METHOD_ORDER = ("oracle", "nominal", "eto", "eto_online", "e2e", "e2e_online")
STYLE = {
    "oracle": dict(color="k", marker="*", ls="--"),
    "nominal": dict(color="tab:gray", marker="D", ls="-"),
    "eto": dict(color="tab:green", marker="s", ls="-"),
    "eto_online": dict(color="tab:green", marker="s", ls=":"),
    "e2e": dict(color="tab:blue", marker="o", ls="-"),
    "e2e_online": dict(color="tab:blue", marker="o", ls=":"),
}
#: methods that have a set (and so a coverage)
SET_METHODS = ("eto", "eto_online", "e2e", "e2e_online")
#: the issue's protocol: seeds required per α (10 at the main level, at least 5 elsewhere)
PROTOCOL_SEEDS = {0.01: 5, 0.05: 5, 0.1: 10, 0.2: 5}
#: coverage "holds" when the mean over seeds is at least 1 − α − this (two points)
COVERAGE_TOL = 0.02


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--table", action="append", default=[], metavar="SET=CSV",
                   help="a set kind (or a label of SET_OF) and its benchmark table (repeatable; "
                   "default: DEFAULT_TABLES)")
    p.add_argument("--out-prefix", default=str(RESULTS / "storage_v2"),
                   help="output prefix: <prefix>_overview.md/.csv/.json, <prefix>_task_loss_vs_alpha.png, "
                   "<prefix>_coverage_vs_alpha.png")
    return p.parse_args(argv)


def parse_tables(specs: list[str]) -> dict[str, Path]:
    """``SET=CSV`` pairs, or the default tables when none are given."""
    if not specs:
        return dict(DEFAULT_TABLES)
    out: dict[str, Path] = {}
    for spec in specs:
        kind, sep, path = spec.partition("=")
        if not sep or not kind or not path:
            raise SystemExit(f"--table must be SET=CSV, got {spec!r}")
        out[kind] = Path(path)
    return out


def load_set(kind: str, csv: Path) -> pd.DataFrame:
    """The set's rows: the table's (only ``set == kind``) plus its ``_online.csv`` if present;
    refuses a mix of code versions or a table without the set."""
    if not csv.exists():
        raise SystemExit(f"{csv} not found (--table {kind}=...)")
    frames = [pd.read_csv(csv)]
    online = csv.with_name(csv.stem + "_online.csv")
    if online.exists():
        frames.append(pd.read_csv(online))
    rows = pd.concat(frames, ignore_index=True)
    set_kind = SET_OF.get(kind, kind)
    rows = rows[(rows["set"] == set_kind)
                & (rows["failed"].astype(str).str.lower() != "true")]
    if rows.empty:
        raise SystemExit(f"{csv} has no finished rows of set {set_kind!r}")
    hashes = sorted(set(rows["code_hash"].astype(str)))
    if len(hashes) > 1:
        raise SystemExit(f"{kind}: rows of {len(hashes)} code versions ({', '.join(hashes)}) in "
                         f"{csv} (+ its _online.csv); rerun them at one commit")
    dup = rows.duplicated(["method", "alpha", "seed"])
    if dup.any():
        raise SystemExit(f"{kind}: duplicate (method, alpha, seed) rows in {csv}")
    return rows


def overview(tables: dict[str, Path]) -> pd.DataFrame:
    """Mean ± std over seeds of task loss and coverage per (set, α, method), with the commit."""
    out = []
    for kind, csv in tables.items():
        rows = load_set(kind, csv)
        commit = str(rows["commit"].iloc[0])[:10]
        for (alpha, method), g in rows.groupby(["alpha", "method"], sort=True):
            out.append({
                "set": kind, "alpha": float(alpha), "method": method, "seeds": len(g),
                "task_loss": g["task_loss"].mean(), "task_loss_std": g["task_loss"].std(ddof=1),
                "coverage": g["coverage"].mean() if method in SET_METHODS else float("nan"),
                "coverage_std": (g["coverage"].std(ddof=1) if method in SET_METHODS
                                 else float("nan")),
                "commit": commit,
            })
    table = pd.DataFrame(out)
    order = {m: i for i, m in enumerate(METHOD_ORDER)}
    table["_o"] = table["method"].map(lambda m: order.get(m, len(order)))
    return table.sort_values(["set", "alpha", "_o"]).drop(columns="_o").reset_index(drop=True)


def protocol(tables: dict[str, Path], required: dict[float, int] | None = None,
             superseded: dict[str, str] | None = None) -> pd.DataFrame:
    """Per (set, α) of the protocol: the seeds it requires, the seeds with every method of
    ``METHOD_ORDER`` finished, and what is missing (``method: seeds``) — what to run next.

    A table in ``superseded`` (default ``SUPERSEDED``) whose replacement is among ``tables``
    owes nothing at an α where it has no rows (``required`` 0, ``missing`` names the
    replacement); where it has rows, it is held to the protocol like any other."""
    required = dict(PROTOCOL_SEEDS if required is None else required)
    superseded = dict(SUPERSEDED if superseded is None else superseded)
    out = []
    for kind, csv in tables.items():
        rows = load_set(kind, csv)
        for alpha, n in sorted(required.items()):
            g = rows[(rows["alpha"] - alpha).abs() < 1e-12]
            if g.empty and superseded.get(kind) in tables:
                out.append({"set": kind, "alpha": alpha, "required": 0, "complete": 0,
                            "missing": f"superseded by {superseded[kind]}"})
                continue
            done = {m: set(int(x) for x in g.loc[g["method"] == m, "seed"]) for m in METHOD_ORDER}
            complete = set.intersection(*done.values())
            want = sorted(set(range(n)).union(*done.values()))  # + seeds begun beyond n
            missing = {m: [x for x in want if x not in done[m]] for m in METHOD_ORDER}
            out.append({"set": kind, "alpha": alpha, "required": n, "complete": len(complete),
                        "missing": "; ".join(f"{m}: {_seed_list(v)}"
                                             for m, v in missing.items() if v)})
    return pd.DataFrame(out)


def _paired(path: Path, method: str, baseline: str) -> dict[float, pd.Series]:
    """Per α, the row of ``method − baseline`` of a benchmark's paired-difference CSV."""
    if not path.exists():
        return {}
    df = pd.read_csv(path)
    df = df[(df["method"] == method) & (df["baseline"] == baseline)]
    return {float(r["alpha"]): r for _, r in df.iterrows()}


def statement(tables: dict[str, Path], tol: float = COVERAGE_TOL) -> pd.DataFrame:
    """Per (set, α) with E2E rows: the paired differences E2E − ETO, E2E − nominal and
    E2E online − nominal (mean and block-bootstrap interval, $/day) and E2E's coverage with
    split conformal and online, each with whether it holds (≥ 1 − α − ``tol``). Refuses a
    paired file whose seed count differs from the table's (written before the table grew)."""
    out = []
    for kind, csv in tables.items():
        rows = load_set(kind, csv)
        pairs = {
            "vs_eto": _paired(csv.with_name(csv.stem + "_paired_vs_eto.csv"), "e2e", "eto"),
            "vs_nominal": _paired(csv.with_name(csv.stem + "_paired_vs_nominal.csv"), "e2e",
                                  "nominal"),
            # online recalibration run afterwards (storage_online_recalibration.py), else the
            # benchmark's own e2e_online method
            "online_vs_nominal": (
                _paired(csv.with_name(csv.stem + "_online_paired.csv"), "e2e_online", "nominal")
                or _paired(csv.with_name(csv.stem + "_paired_vs_nominal.csv"), "e2e_online",
                           "nominal")),
        }
        for alpha in sorted(set(rows["alpha"].astype(float))):
            at = rows[(rows["alpha"] - alpha).abs() < 1e-12]
            e2e, onl = at[at["method"] == "e2e"], at[at["method"] == "e2e_online"]
            if e2e.empty:
                continue
            rec: dict[str, object] = {"set": kind, "alpha": alpha, "seeds": len(e2e),
                                      "target": 1 - alpha}
            for key, by_alpha in pairs.items():
                r = by_alpha.get(alpha)
                want = len(onl) if key == "online_vs_nominal" else len(e2e)
                if r is not None and int(r["seeds"]) != want:
                    raise SystemExit(f"{kind} α={alpha:g}: {key} paired file has {int(r['seeds'])}"
                                     f" seeds, the table {want}; rerun the benchmark's summary")
                for col, src in (("", "mean_diff"), ("_lo", "ci_lo"), ("_hi", "ci_hi")):
                    rec[key + col] = float(r[src]) if r is not None else float("nan")
            for key, m in (("eto_split", "eto"), ("eto_online", "eto_online")):
                g = at[at["method"] == m]
                rec[f"coverage_{key}"] = float(g["coverage"].mean()) if not g.empty else float(
                    "nan")
            for key, g in (("split", e2e), ("online", onl)):
                cov = float(g["coverage"].mean()) if not g.empty else float("nan")
                rec[f"coverage_{key}"] = cov
                rec[f"holds_{key}"] = (None if pd.isna(cov) else bool(cov >= 1 - alpha - tol))
            out.append(rec)
    return pd.DataFrame(out)


def statement_markdown(table: pd.DataFrame, tol: float = COVERAGE_TOL) -> str:
    def iv(r: object, key: str) -> str:
        m = getattr(r, key)
        if pd.isna(m):
            return "—"
        return f"{m:+.2f} [{getattr(r, key + '_lo'):+.2f}, {getattr(r, key + '_hi'):+.2f}]"

    def cov(r: object, key: str) -> str:
        c, h = getattr(r, f"coverage_{key}"), getattr(r, f"holds_{key}")
        return "—" if pd.isna(c) else f"{c:.3f} ({'holds' if h else 'fails'})"

    def eto(r: object) -> str:
        a, b = r.coverage_eto_split, r.coverage_eto_online
        return " → ".join("—" if pd.isna(x) else f"{x:.3f}" for x in (a, b))

    lines = ["Storage v2, chronological split: per set and α, E2E against ETO and against the "
             "nominal dispatch (realised cost, $/day, negative = E2E cheaper; paired per test "
             "day over seeds, 95 % block-bootstrap interval), and whether E2E's coverage holds "
             f"under the shift (mean over seeds ≥ 1 − α − {tol:g}) with split conformal and "
             "with online recalibration (ACI on past test days, nothing retrained).", "",
             "| set | α | seeds | E2E − ETO | E2E − nominal | E2E online − nominal | "
             "E2E coverage split | E2E coverage online | ETO coverage split → online | target |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        lines.append(f"| {r.set} | {r.alpha:g} | {r.seeds} | {iv(r, 'vs_eto')} | "
                     f"{iv(r, 'vs_nominal')} | {iv(r, 'online_vs_nominal')} | "
                     f"{cov(r, 'split')} | {cov(r, 'online')} | {eto(r)} | {r.target:.2f} |")
    return "\n".join(lines) + "\n"


def _seed_list(seeds: list[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"``."""
    parts, i = [], 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        parts.append(str(seeds[i]) if i == j else f"{seeds[i]}-{seeds[j]}")
        i = j + 1
    return ", ".join(parts)


def protocol_markdown(table: pd.DataFrame) -> str:
    lines = ["Storage v2 protocol status (chronological split): seeds required per (set, α), "
             "seeds with every method (" + ", ".join(METHOD_ORDER) + ") finished, and the "
             "cells still to run.", "",
             "| set | α | required | complete | missing |", "|---|---|---|---|---|"]
    for r in table.itertuples():
        mark = "" if r.complete >= r.required else " (short)"
        if r.required == 0:
            mark = " (not owed)"
        lines.append(f"| {r.set} | {r.alpha:g} | {r.required} | {r.complete}{mark} | "
                     f"{r.missing or '—'} |")
    return "\n".join(lines) + "\n"


def markdown(table: pd.DataFrame) -> str:
    lines = ["Storage v2 overview: realised cost ($/day, negative = profit) and test coverage, "
             "mean ± std over seeds, chronological split. Each set's rows come from one commit; "
             "do not compare numbers across sets of different commits.", "",
             "| set | commit | α | method | seeds | task loss | coverage |", "|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        tl = f"{r.task_loss:.2f}" + ("" if pd.isna(r.task_loss_std) else f" ± {r.task_loss_std:.2f}")
        if pd.isna(r.coverage):
            cov = "—"
        else:
            cov = f"{r.coverage:.3f}" + ("" if pd.isna(r.coverage_std)
                                         else f" ± {r.coverage_std:.3f}")
        lines.append(f"| {r.set} | `{r.commit}` | {r.alpha:g} | {r.method} | {r.seeds} | {tl} | "
                     f"{cov} |")
    return "\n".join(lines) + "\n"


def plot(table: pd.DataFrame, metric: str, path: Path) -> None:
    """One panel per set: ``metric`` against α per method (mean ± std over seeds)."""
    plt = pyplot()
    kinds = list(dict.fromkeys(table["set"]))
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 3.8), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        g = table[table["set"] == kind]
        for method in METHOD_ORDER:
            m = g[g["method"] == method].sort_values("alpha")
            if m.empty or (metric == "coverage" and method not in SET_METHODS):
                continue
            ax.errorbar(m["alpha"], m[metric], yerr=m[f"{metric}_std"].fillna(0.0), capsize=3,
                        label=method, **STYLE[method])
        a = sorted(set(g["alpha"]))
        if metric == "coverage":
            ax.plot(a, [1 - x for x in a], color="k", lw=0.8, label="target 1 − α")
        ax.set_xscale("log")
        ax.set_xticks(a, [f"{x:g}" for x in a])
        ax.minorticks_off()
        ax.set_title(f"{kind} (commit {g['commit'].iloc[0][:7]})", fontsize=10)
        ax.set_xlabel("α")
        ax.set_ylabel("realised cost $/day" if metric == "task_loss" else "test coverage")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    tables = parse_tables(args.table)
    table = overview(tables)
    prefix = Path(args.out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    write_table(prefix.with_name(prefix.name + "_overview.md"), table, markdown(table))
    status = protocol(tables)
    write_table(prefix.with_name(prefix.name + "_protocol.md"), status, protocol_markdown(status))
    said = statement(tables)
    write_table(prefix.with_name(prefix.name + "_statement.md"), said, statement_markdown(said))
    plot(table, "task_loss", prefix.with_name(prefix.name + "_task_loss_vs_alpha.png"))
    plot(table, "coverage", prefix.with_name(prefix.name + "_coverage_vs_alpha.png"))
    print(markdown(table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
