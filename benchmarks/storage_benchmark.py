"""PJM storage benchmark: the full protocol of DESIGN 3, cell by cell, resumable.

A cell is (method, set, alpha, seed). Cells run in the order seed -> alpha -> set -> method, so
complete seeds (every set and method at one alpha) finish first; alphas run in the order given
(default 0.1, 0.05, 0.2, 0.01). Each finished cell is appended at once to
``benchmarks/results/storage_benchmark.csv`` (``..._shuffle.csv`` for the no-shift variant) and
skipped when the script is rerun. After every cell the summary table
(``storage_benchmark_summary.md`` / ``.csv``, mean ± std over seeds) and the plot of task loss
against alpha (``storage_benchmark_task_loss_vs_alpha.png``) are rewritten.

ETO models are trained once per (seed, set) and cached beside the CSV in ``<csv stem>_run/``
(git-ignored); E2E fine-tunes a copy of that ETO model with calibration inside the loop.

    python benchmarks/storage_benchmark.py                    # full protocol, shifted test split
    python benchmarks/storage_benchmark.py --shuffle          # random test split (no shift)
    python benchmarks/storage_benchmark.py --seeds 0 --alphas 0.1 --sets box   # a subset
    python benchmarks/storage_benchmark.py --plan             # list the cells and which are done
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path

import pandas as pd
import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import tbro  # noqa: E402
from tbro_domains.storage.domain import (  # noqa: E402
    StorageDomain,
    write_storage_report,
)

RESULTS = REPO / "benchmarks" / "results"
KEY = ["method", "set", "alpha", "seed"]


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


def _ints(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-path", default="", help="storage_data.csv (default: $TBRO_PJM_DATA "
                   "or ../shared/data/pjm/storage_data.csv from the repo root)")
    p.add_argument("--shuffle", action="store_true", help="random test days (no shift)")
    p.add_argument("--seeds", type=_ints, default=list(range(10)), help="e.g. 0-9 or 0,3")
    p.add_argument("--alphas", type=_floats, default=[0.1, 0.05, 0.2, 0.01])
    p.add_argument("--sets", default="box,ellipsoid,picnn")
    p.add_argument("--methods", default="eto,e2e")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a StorageConfig key of the 'full' preset (repeatable)")
    p.add_argument("--out", default="", help="results CSV (default benchmarks/results/"
                   "storage_benchmark[_shuffle].csv)")
    p.add_argument("--plan", action="store_true", help="print the cells and exit")
    p.add_argument("--report-only", action="store_true",
                   help="rewrite the summary table and plot from the CSV and exit")
    return p.parse_args(argv)


def cell_list(args: argparse.Namespace) -> list[tuple[str, str, float, int]]:
    """(method, set, alpha, seed) in run order: seed, then alpha, then set, then method."""
    sets = [s for s in args.sets.split(",") if s]
    methods = [m for m in args.methods.split(",") if m]
    return [(m, k, a, s) for s in args.seeds for a in args.alphas for k in sets for m in methods]


def _done(csv_path: Path) -> set[tuple[str, str, float, int]]:
    if not csv_path.exists():
        return set()
    df = pd.read_csv(csv_path)
    return {(r.method, r.set, float(r.alpha), int(r.seed)) for r in df.itertuples()}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    suffix = "_shuffle" if args.shuffle else ""
    csv_path = Path(args.out) if args.out else RESULTS / f"storage_benchmark{suffix}.csv"
    run_dir = csv_path.with_name(csv_path.stem + "_run")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / ".gitignore").write_text("*\n")
    overrides = {}
    for item in args.overrides:
        k, _, v = item.partition("=")
        overrides[k] = tbro.config.parse_value(v)
    # Cached models and finished rows are only valid for identical settings.
    settings = {"shuffle": args.shuffle, "overrides": overrides}
    stamp = run_dir / "benchmark_settings.json"
    if stamp.exists() and json.loads(stamp.read_text()) != settings:
        raise SystemExit(f"--set/--shuffle differ from the settings this run started with "
                         f"({stamp}); use another --out to start a separate benchmark")
    tbro.io.atomic_write_json(stamp, settings)
    if args.report_only:
        write_storage_report(pd.read_csv(csv_path),
                             csv_path.with_name(csv_path.stem + "_summary.md"),
                             csv_path.with_name(csv_path.stem + "_task_loss_vs_alpha.png"))
        return 0
    prov = tbro.provenance.provenance()
    if csv_path.exists():
        old = pd.read_csv(csv_path)
        codes = set(old["code_hash"].astype(str)) if "code_hash" in old else {"(none recorded)"}
        if codes - {prov["code_hash"]}:
            raise SystemExit(f"{csv_path} holds rows from other code (code_hash {sorted(codes)}, "
                             f"this is {prov['code_hash']}); never mix code versions in one table: "
                             "use another --out")
    cells = cell_list(args)
    done = _done(csv_path)
    pending = [c for c in cells if c not in done]
    print(f"storage benchmark: {len(cells)} cells, {len(cells) - len(pending)} done, "
          f"{len(pending)} to run -> {csv_path}", flush=True)
    if args.plan:
        for c in cells:
            print(("done " if c in done else "pending ") + " ".join(map(str, c)))
        return 0
    for method, kind, alpha, seed in pending:
        cfg = {"seeds": [seed], "sets": [kind], "methods": [method], "alphas": [alpha],
               "shuffle": args.shuffle, "data_path": args.data_path, **overrides}
        domain = StorageDomain.from_preset("full", cfg)
        t0 = time.perf_counter()
        domain.run(run_dir, progress=False)
        seconds = time.perf_counter() - t0
        res = pd.read_csv(run_dir / "results.csv")
        hit = res[(res.method == method) & (res.set == kind) & (res.seed == seed)
                  & ((res.alpha - alpha).abs() < 1e-12)]
        if hit.empty:
            raise RuntimeError(f"cell {method} {kind} {alpha} {seed}: no row in results.csv")
        row = hit.iloc[-1].to_dict()
        row.update({"split": "shuffle" if args.shuffle else "shift", "cell_seconds": seconds,
                    "finished_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")})
        tbro.io.append_csv_row(csv_path, row)
        print(f"[{row['finished_utc']}] {method:4s} {kind:9s} a={alpha:<5g} seed={seed} "
              f"task={row['task_loss']:.3f} pf={row['extra_perfect_foresight']:.3f} "
              f"cov={row['coverage']:.3f} ({seconds:.0f}s)", flush=True)
        results = pd.read_csv(csv_path)
        write_storage_report(results, csv_path.with_name(csv_path.stem + "_summary.md"),
                             csv_path.with_name(csv_path.stem + "_task_loss_vs_alpha.png"))
    if not pending and csv_path.exists():
        results = pd.read_csv(csv_path)
        write_storage_report(results, csv_path.with_name(csv_path.stem + "_summary.md"),
                             csv_path.with_name(csv_path.stem + "_task_loss_vs_alpha.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
