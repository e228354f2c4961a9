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
