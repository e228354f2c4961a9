"""Result tables and plots: summaries by a column spec, markdown tables, atomic figures.

One implementation for every domain: :func:`summarize` groups result rows (default by set,
method and α) into mean / std / count columns, :func:`format_table` renders a summary as a
markdown table of ``mean ± std`` cells from a list of :class:`Column` specs, and
:func:`save_figure` writes a matplotlib figure atomically (a partial file never appears).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tbro.io import atomic_write_csv, atomic_write_json, atomic_write_text

GROUP = ("set", "method", "alpha")
METRICS = ("mse", "task_loss", "coverage")


@dataclass(frozen=True)
class Column:
    """One table column: the metric ``key`` (summary has ``key_mean``/``key_std``), its header
    ``label`` and a format spec ``fmt`` for mean and std (e.g. ``".3f"``; default ``".4g"``)."""

    key: str
    label: str | None = None
    fmt: str = ".4g"


def summarize(results: pd.DataFrame, metrics: Sequence[str] = METRICS,
              by: Sequence[str] = GROUP, sort: bool = False) -> pd.DataFrame:
    """Mean and std over seeds of each metric per group; ``seeds`` counts rows per group.

    Metrics that are not columns of ``results`` are skipped; ``extra_*`` columns are added.
    """
    if results.empty:
        return pd.DataFrame()
    cols = [m for m in metrics if m in results.columns]
    cols += [m for m in results.columns if m.startswith("extra_") and m not in cols]
    g = results.groupby(list(by), sort=sort)
    out = g[cols].agg(["mean", "std"])
    out.columns = [f"{m}_{s}" for m, s in out.columns]
    out["seeds"] = g.size()
    if "seed" in results.columns:
        out["seed_list"] = g["seed"].apply(lambda s: ",".join(str(int(v)) for v in sorted(s)))
    return out.reset_index()


def format_table(summary: pd.DataFrame, columns: Sequence[Column | str] = METRICS,
                 by: Sequence[str] = GROUP, labels: dict[str, dict[Any, str]] | None = None) -> str:
    """Markdown table with ``mean ± std`` cells (std ``n/a`` where one seed gave it).

    ``labels`` renames group values, e.g. ``{"method": {"e2e": "NeuRO"}}``.
    """
    if summary.empty:
        return "(no results)"
    cols = [c if isinstance(c, Column) else Column(c) for c in columns]
    cols = [c for c in cols if f"{c.key}_mean" in summary.columns]
    labels = labels or {}
    head = [*by, *(c.label or c.key for c in cols), "seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        cells = []
        for k in by:
            v = r[k]
            cells.append(labels.get(k, {}).get(v, f"{v:g}" if isinstance(v, float) else str(v)))
        for c in cols:
            m, s = r[f"{c.key}_mean"], r.get(f"{c.key}_std", float("nan"))
            sd = "n/a" if pd.isna(s) else f"{s:{c.fmt}}"
            cells.append(f"{m:{c.fmt}} ± {sd}")
        cells.append(str(int(r["seeds"])))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_table(path: Path, summary: pd.DataFrame, markdown: str) -> None:
    """``path`` with suffixes .csv, .json and .md, each written atomically."""
    path = Path(path)
    atomic_write_csv(path.with_suffix(".csv"), summary)
    atomic_write_json(path.with_suffix(".json"), summary.to_dict("records"))
    atomic_write_text(path.with_suffix(".md"), markdown + "\n")


def pyplot() -> Any:
    """matplotlib's pyplot on the non-interactive Agg backend (safe in workers and CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path, dpi: int = 120) -> None:
    """Save ``fig`` to ``path`` atomically (temporary file + rename) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi)
        tmp.replace(path)
    finally:
        pyplot().close(fig)
        tmp.unlink(missing_ok=True)


def write_summary(run_dir: Path, summary: pd.DataFrame) -> None:
    """The core summary as ``summary.{csv,json,md}`` and a task-loss bar chart ``summary.png``."""
    write_table(Path(run_dir) / "summary", summary, format_table(summary))
    if not summary.empty and "task_loss_mean" in summary.columns:
        plot_summary(summary, Path(run_dir) / "summary.png")


def plot_summary(summary: pd.DataFrame, path: Path) -> None:
    """Bar chart of test task loss (mean ± std over seeds) per set and method, one panel per α."""
    plt = pyplot()
    alphas = sorted(summary["alpha"].unique())
    fig, axes = plt.subplots(1, len(alphas), figsize=(4 + 3 * len(alphas), 3.5), squeeze=False)
    for ax, a in zip(axes[0], alphas, strict=True):
        part = summary[summary["alpha"] == a]
        labels = [f"{r['set']}\n{r['method']}" for _, r in part.iterrows()]
        ax.bar(range(len(part)), part["task_loss_mean"], yerr=part["task_loss_std"].fillna(0),
               color=["#4c72b0" if m == "eto" else "#dd8452" for m in part["method"]])
        ax.set_xticks(range(len(part)), labels, fontsize=8)
        ax.set_title(f"alpha = {a:g}")
        ax.set_ylabel("test task loss")
    fig.tight_layout()
    save_figure(fig, path)


def loss_file(run_dir: Path, method: str, kind: str, alpha: float, seed: int) -> Path:
    """Where a cell's per-member losses live (written by the runner, read here)."""
    return Path(run_dir) / "losses" / f"{method}_{kind}_a{alpha}_seed{seed}.csv"


def block_bootstrap_ci(diffs: np.ndarray, block: int = 7, n_boot: int = 2000, level: float = 0.95,
                       seed: int = 0) -> tuple[float, float]:
    """CI of the mean of the column means of ``diffs`` (members x seeds) by a moving-block
    bootstrap over members (rows), the same blocks for every seed; NaN entries are ignored."""
    n = diffs.shape[0]
    if n < 2:
        return float("nan"), float("nan")
    block = max(1, min(block, n))
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, n - block + 1, size=(n_boot, -(-n // block)))
    idx = (starts[:, :, None] + np.arange(block)).reshape(n_boot, -1)[:, :n]
    stats = np.nanmean(np.nanmean(diffs[idx], axis=1), axis=1)
    a = (1 - level) / 2
    return float(np.quantile(stats, a)), float(np.quantile(stats, 1 - a))


def paired_differences(run_dir: Path, results: pd.DataFrame, baseline: str = "eto",
                       block: int = 7, scale: float = 1.0, column: str = "loss") -> pd.DataFrame:
    """Per (set, α, method): the paired difference of realised loss against ``baseline`` on the
    same test members (method − baseline; negative = the method is better).

    Each cell's per-member losses are read from ``run_dir/losses``. ``mean_diff`` is the mean
    over seeds of the per-seed mean difference; ``ci_lo``/``ci_hi``: 95 % moving-block bootstrap
    over test members (blocks of ``block`` consecutive members — days — resampled jointly for
    all seeds, which keeps the day-to-day dependence); ``t_lo``/``t_hi``: the normal-theory
    interval treating members as independent, for reference; ``better``: share of (member, seed)
    pairs where the method's loss is lower. Members are paired by position, so every seed must
    have the same test members in the same order (true for chronological splits). Losses are
    multiplied by ``scale`` (e.g. a domain's task-loss unit in dollars). ``column``: which
    per-member column of the loss files to compare (``loss``, or a domain's decision metric).
    """
    rows = []
    if results.empty:
        return pd.DataFrame()
    for (kind, alpha), g in results.groupby(["set", "alpha"], sort=False):
        seeds = sorted(int(s) for s in g.loc[g["method"] == baseline, "seed"])
        for method in [m for m in dict.fromkeys(g["method"]) if m != baseline]:
            cols = []
            for seed in seeds:
                fm = loss_file(run_dir, method, kind, alpha, seed)
                fb = loss_file(run_dir, baseline, kind, alpha, seed)
                if fm.exists() and fb.exists():
                    dm, db = pd.read_csv(fm), pd.read_csv(fb)
                    if column not in dm or column not in db:
                        continue
                    lm, lb = dm[column].to_numpy(), db[column].to_numpy()
                    if len(lm) == len(lb):
                        cols.append(scale * (lm - lb))
            if not cols or len({len(c) for c in cols}) != 1:
                continue
            d = np.stack(cols, axis=1)
            valid = d[~np.isnan(d)]
            lo, hi = block_bootstrap_ci(d, block=block)
            mean = float(np.nanmean(np.nanmean(d, axis=0)))
            se = float(np.nanstd(valid, ddof=1) / np.sqrt(len(valid))) if len(valid) > 1 else np.nan
            rows.append({"set": kind, "alpha": alpha, "method": method, "baseline": baseline,
                         "mean_diff": mean, "ci_lo": lo, "ci_hi": hi, "t_lo": mean - 1.96 * se,
                         "t_hi": mean + 1.96 * se, "better": float(np.mean(valid < 0)),
                         "members": d.shape[0], "seeds": d.shape[1]})
    return pd.DataFrame(rows)


def format_paired(table: pd.DataFrame, baseline: str, unit: str = "") -> str:
    """Markdown table of :func:`paired_differences` (``unit`` labels the difference column)."""
    if table.empty:
        return "(no paired results)"
    u = f" ({unit})" if unit else ""
    head = ["set", "alpha", "method", f"mean diff vs {baseline}{u}", "95% block-bootstrap CI",
            "better on", "members × seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in table.iterrows():
        lines.append(f"| {r['set']} | {r['alpha']:g} | {r['method']} | {r['mean_diff']:.4g} | "
                     f"[{r['ci_lo']:.4g}, {r['ci_hi']:.4g}] | {r['better']:.0%} | "
                     f"{int(r['members'])} × {int(r['seeds'])} |")
    return "\n".join(lines)
