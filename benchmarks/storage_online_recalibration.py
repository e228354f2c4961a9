"""Online recalibration of trained E2E models: does adaptive conformal restore their coverage?

The storage benchmark evaluates E2E with split conformal only (``e2e``), and ETO with split and
with online calibration (``eto`` / ``eto_online``). This script takes a finished benchmark table
and its run folder, loads each E2E cell's trained model (nothing is retrained) and evaluates it
with the threshold recalibrated online as test days arrive — :class:`tbro.OnlineConformal` with
the run's ``online_gamma`` / ``online_window``, the same calibrator as ``eto_online`` — as method
``e2e_online``. Its rows go to ``<csv stem>_online.csv`` (provenance of the checkout that
evaluated them), its per-day losses beside the others in ``<csv stem>_run/losses/``, and the
paired per-day differences of ``e2e_online`` against ``e2e``, ``eto_online`` and ``nominal`` to
``<csv stem>_online_paired.md`` / ``.csv``.

The models were made by the code that trained them, so the script refuses to evaluate them in a
checkout with another ``code_hash`` than the table's rows: run it in a checkout of the commit the
rows name (benchmark scripts are not part of the code hash, so a newer copy of this file may be
used there).

    python benchmarks/storage_online_recalibration.py \\
        --csv benchmarks/results/storage_e2e_selected_ellipsoid.csv
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from tqdm.auto import tqdm

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import tbro  # noqa: E402
from tbro.config import from_dict, to_dict  # noqa: E402
from tbro.domain import METHODS  # noqa: E402
from tbro.experiment import GRID_FIELDS, Cell  # noqa: E402
from tbro.report import (  # noqa: E402
    format_paired,
    loss_file,
    paired_differences,
    pyplot,
    save_figure,
    write_table,
)
from tbro.training.trainers import evaluate_with_losses  # noqa: E402
from tbro_domains.storage.domain import StorageDomain  # noqa: E402

BASELINES = ("e2e", "eto_online", "nominal")
KEY = ["method", "set", "alpha", "seed"]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--csv", required=True, help="a storage benchmark table (its run folder is "
                   "<stem>_run beside it)")
    p.add_argument("--method", default="e2e", help="the E2E method whose models to recalibrate")
    p.add_argument("--out", default="", help="rows of the recalibrated cells (default "
                   "<csv stem>_online.csv)")
    return p.parse_args(argv)


def load_domain(run_dir: Path) -> StorageDomain:
    """The run's domain, rebuilt from its ``config.json`` (grid fields left at the defaults)."""
    path = run_dir / "config.json"
    if not path.exists():
        raise SystemExit(f"{path} not found: --csv must name a benchmark table whose run folder "
                         "is beside it")
    config = json.loads(path.read_text())
    if config.pop("domain", "storage") != StorageDomain.name:
        raise SystemExit(f"{path} is not a storage run")
    for k in GRID_FIELDS:
        config.pop(k, None)
    return StorageDomain(from_dict(StorageDomain.Config, config))


def check_code(rows: pd.DataFrame, csv_path: Path) -> None:
    """Refuse when the table's rows came from other code than this checkout's."""
    prov = tbro.provenance.provenance()
    codes = set(rows["code_hash"].astype(str)) if "code_hash" in rows else {"(none recorded)"}
    if codes != {prov["code_hash"]}:
        commits = sorted(set(rows["commit"].astype(str))) if "commit" in rows else []
        raise SystemExit(f"{csv_path}'s models were made by code_hash {sorted(codes)} (commit "
                         f"{commits}); this checkout is {prov['code_hash']}: run this script in "
                         "a checkout of that commit")


def recalibrate(domain: StorageDomain, run_dir: Path, cell: Cell) -> dict[str, Any]:
    """Evaluate the trained model of ``cell`` with online calibration; write its per-day losses
    as method ``<method>_online``; return the result row (without provenance)."""
    splits = domain.data(cell.seed)
    task = domain.task(splits)
    path = run_dir / "models" / f"{cell.model_stem}.pt"
    if not path.exists():
        raise SystemExit(f"{path} not found: the cell {cell.name} has no trained model")
    model = domain.make_predictor(cell.set, splits)
    model.load_state_dict(tbro.io.load_checkpoint(path))
    model.eval()
    members: dict[str, torch.Tensor] = {}
    cfg = domain.config
    # older checkouts (before per-member decision metrics) take no ``members``
    extra = ({"members": members}
             if "members" in inspect.signature(evaluate_with_losses).parameters else {})
    m, losses = evaluate_with_losses(
        model, task, splits, cell.alpha, decision="online",
        online={"gamma": cfg.online_gamma, "window": cfg.online_window}, **extra)
    m.update(domain.extra_metrics(cell.set, model, splits, cell.alpha, task))
    method = f"{cell.method}_online"
    tbro.io.atomic_write_csv(loss_file(run_dir, method, cell.set, cell.alpha, cell.seed),
                             [{"index": i, "loss": float(v),
                               **{k: float(col[i]) for k, col in members.items()}}
                              for i, v in enumerate(losses.tolist())])
    return {"seed": cell.seed, "set": cell.set, "method": method, "alpha": cell.alpha, **m}


def coverage_table(rows: pd.DataFrame, method: str) -> pd.DataFrame:
    """Mean / std / seeds of coverage and task loss per (set, α, method) for the split and the
    online variants of ETO and of ``method``."""
    keep = rows[rows["method"].isin(["eto", "eto_online", method, f"{method}_online"])]
    g = keep.groupby(["set", "alpha", "method"], sort=True)
    return pd.DataFrame({"coverage": g["coverage"].mean(), "coverage_std": g["coverage"].std(),
                         "task_loss": g["task_loss"].mean(),
                         "task_loss_std": g["task_loss"].std(),
                         "seeds": g["seed"].nunique()}).reset_index()


def plot_coverage(table: pd.DataFrame, path: Path) -> None:
    """Coverage (mean ± std over seeds) against α per set: split conformal (solid) vs online
    (dotted), ETO (squares) and E2E (circles), with the target 1 − α."""
    plt = pyplot()
    kinds = sorted(set(table["set"]))
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 3.6), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        g = table[table["set"] == kind]
        for method, grp in g.groupby("method", sort=True):
            grp = grp.sort_values("alpha")
            online = method.endswith("_online")
            ax.errorbar(grp["alpha"], grp["coverage"], yerr=grp["coverage_std"].fillna(0.0),
                        ls=":" if online else "-", marker="s" if method.startswith("eto") else "o",
                        capsize=3, label=method)
        a = sorted(set(g["alpha"]))
        ax.plot(a, [1 - x for x in a], color="k", lw=0.8, label="target 1 − α")
        ax.set_title(f"{kind}: test coverage under the shift")
        ax.set_xlabel("α")
        ax.set_ylabel("coverage")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def markdown(table: pd.DataFrame) -> str:
    """A plain markdown table (4 significant digits)."""
    cols = list(table.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in table.itertuples(index=False):
        lines.append("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v)
                                       for v in r) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    csv_path = Path(args.csv)
    if not csv_path.exists():
        raise SystemExit(f"--csv {csv_path} not found")
    run_dir = csv_path.with_name(csv_path.stem + "_run")
    out = Path(args.out) if args.out else csv_path.with_name(csv_path.stem + "_online.csv")
    if METHODS.get(args.method) is None:
        e2e = sorted(m for m, agg in METHODS.items() if agg)
        raise SystemExit(f"--method must be an E2E method ({e2e}), got {args.method!r}: the "
                         "baselines have eto_online already")
    rows = pd.read_csv(csv_path)
    src = rows[rows["method"] == args.method]
    if src.empty:
        raise SystemExit(f"--method {args.method!r} has no rows in {csv_path}")
    check_code(rows, csv_path)
    domain = load_domain(run_dir)
    cfg = domain.config
    prov = tbro.provenance.provenance({"domain": domain.name, **to_dict(cfg),
                                       "evaluation": "online", "method": args.method})
    done = (set(map(tuple, pd.read_csv(out)[["set", "alpha", "seed"]].itertuples(index=False)))
            if out.exists() else set())
    for r in tqdm(list(src.itertuples()), desc="online recalibration"):
        key = (r.set, float(r.alpha), int(r.seed))
        if key in done:
            continue
        cell = Cell(int(r.seed), r.set, args.method, float(r.alpha))
        row = recalibrate(domain, run_dir, cell)
        tbro.io.append_csv_row(out, {**row, **prov, "source_commit": r.commit,
                                    "source_config_hash": r.config_hash})
    new = pd.read_csv(out)
    both = pd.concat([rows, new], ignore_index=True)
    tables, text = [], []
    for baseline in BASELINES:
        if baseline not in set(rows["method"]):
            continue
        paired = paired_differences(run_dir, both, baseline)
        if paired.empty:
            continue
        paired = paired[paired["method"] == f"{args.method}_online"]
        tables.append(paired)
        text.append(format_paired(paired, baseline, "$/day"))
    cov = coverage_table(both, args.method)
    write_table(out.with_name(out.stem + "_paired"), pd.concat(tables, ignore_index=True),
                "Online recalibration of the trained E2E models (nothing retrained): paired "
                "per-day differences of realised cost (chronological test days x seeds)\n\n"
                + "\n\n".join(text) + "\n\nCoverage and task loss per method (mean, std, "
                "seeds):\n\n" + markdown(cov))
    plot_coverage(cov, out.with_name(out.stem + "_coverage_vs_alpha.png"))
    print(cov.to_string())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
