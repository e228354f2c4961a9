"""PJM storage benchmark: the full protocol of DESIGN 3, cell by cell, resumable.

A cell is (method, set, alpha, seed). The whole grid runs through the core's experiment runner
(``tbro.run_experiment``) in the run folder ``<csv stem>_run/`` (git-ignored): ETO models once per
(seed, set), then the cells, each written to ``<csv stem>_run/results.csv`` as it finishes and
skipped when the script is rerun, on the chosen executor (``--executor process --workers 2``:
two cells at a time). The finished rows are then published to
``benchmarks/results/storage_benchmark.csv`` (``..._shuffle.csv`` for the no-shift variant) with
their wall time, and the summary table (``storage_benchmark_summary.md`` / ``.csv``, mean ± std
over seeds) and the plots of task loss and of coverage against alpha
(``storage_benchmark_task_loss_vs_alpha.png``, ``..._coverage_vs_alpha.png``) are rewritten.
E2E fine-tunes a copy of the cell's ETO model with calibration inside the loop.

    python benchmarks/storage_benchmark.py                    # full protocol, shifted test split
    python benchmarks/storage_benchmark.py --shuffle          # random test split (no shift)
    python benchmarks/storage_benchmark.py --seeds 0 --alphas 0.1 --sets box   # a subset
    python benchmarks/storage_benchmark.py --executor process --workers 2      # 2 cells at a time
    python benchmarks/storage_benchmark.py --plan             # list the cells and which are done
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import tbro  # noqa: E402
from tbro.experiment import Cell  # noqa: E402
from tbro.report import format_paired, paired_differences, write_table  # noqa: E402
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
    p.add_argument("--methods", default="eto,eto_online,nominal,oracle,e2e")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a StorageConfig key of the 'full' preset (repeatable)")
    p.add_argument("--out", default="", help="results CSV (default benchmarks/results/"
                   "storage_benchmark[_shuffle].csv)")
    p.add_argument("--executor", default="inline", choices=["inline", "process", "ray"])
    p.add_argument("--workers", type=int, default=1, help="parallel cells (process / ray)")
    p.add_argument("--plan", action="store_true", help="print the cells and exit")
    p.add_argument("--report-only", action="store_true",
                   help="rewrite the summary table and plot from the CSV and exit")
    p.add_argument("--publish-only", action="store_true",
                   help="publish the cells finished so far in the run folder (e.g. while a long "
                        "run is still going) and exit")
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


def day_draw_caption(shuffle: bool, overrides: dict[str, Any]) -> str:
    """How the paired tables' test days were drawn, for their caption: the chronological test
    days, or (``--shuffle``) one random draw shared by every seed, or each seed's own draw
    (``--set shuffle_test_seed=null``)."""
    if not shuffle:
        return "chronological test days shared by all seeds"
    if overrides.get("shuffle_test_seed", 0) is None:
        return "random test days, each seed its own draw"
    return "random test days, one draw shared by all seeds"


def publish(run_dir: Path, csv_path: Path, cells: list[tuple[str, str, float, int]],
            shuffle: bool, days: str = "chronological test days shared by all seeds") -> None:
    """Append the run folder's rows of ``cells`` that the benchmark CSV lacks (with their wall
    time from ``timings.csv``), rewrite the summary table and the plot, the paired tables, and
    copy the per-epoch E2E histories to ``<csv stem>_histories/``."""
    res_path = run_dir / "results.csv"
    if res_path.exists():
        res = pd.read_csv(res_path)
        timings = (pd.read_csv(run_dir / "timings.csv") if (run_dir / "timings.csv").exists()
                   else pd.DataFrame(columns=["job", "seconds"]))
        seconds = dict(zip(timings["job"], timings["seconds"], strict=True))
        done = _done(csv_path)
        wanted = set(cells)
        for r in res.to_dict("records"):
            key = (r["method"], r["set"], float(r["alpha"]), int(r["seed"]))
            if key not in wanted or key in done:
                continue
            name = Cell(key[3], key[1], key[0], key[2]).name
            r.update({"split": "shuffle" if shuffle else "shift",
                      "cell_seconds": seconds.get(name, float("nan")),
                      "finished_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")})
            tbro.io.append_csv_row(csv_path, r)
            done.add(key)
    if csv_path.exists():
        write_storage_report(pd.read_csv(csv_path),
                             csv_path.with_name(csv_path.stem + "_summary.md"),
                             csv_path.with_name(csv_path.stem + "_task_loss_vs_alpha.png"))
    hist_dir = csv_path.with_name(f"{csv_path.stem}_histories")
    for h in sorted((run_dir / "models").glob("*_history.csv")):  # per-epoch E2E histories
        hist_dir.mkdir(exist_ok=True)
        tbro.io.atomic_write_text(hist_dir / h.name, h.read_text())
    if csv_path.exists():  # every row of the table, not only the last command's grid
        rows = pd.read_csv(csv_path)
        for baseline in ("eto", "nominal"):
            if baseline in set(rows["method"]):
                paired = paired_differences(run_dir, rows, baseline)
                write_table(csv_path.with_name(f"{csv_path.stem}_paired_vs_{baseline}"), paired,
                            f"Paired per-day differences of realised cost against {baseline} "
                            f"(test days x seeds, {days})"
                            "\n\n" + format_paired(paired, baseline, "$/day"))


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
    if args.publish_only:
        publish(run_dir, csv_path, cells, args.shuffle, day_draw_caption(args.shuffle, overrides))
        return 0
    if args.plan:
        for c in cells:
            print(("done " if c in done else "pending ") + " ".join(map(str, c)))
        return 0
    cfg = {"seeds": list(args.seeds), "sets": [k for k in args.sets.split(",") if k],
           "methods": [m for m in args.methods.split(",") if m], "alphas": list(args.alphas),
           "shuffle": args.shuffle, "data_path": args.data_path, **overrides}
    domain = StorageDomain.from_preset("full", cfg)
    failed: Exception | None = None
    if pending:
        try:
            domain.run(run_dir, progress=True, executor=args.executor, workers=args.workers,
                       threads=1)
        except tbro.IncompleteGridError as exc:  # publish what finished, then report
            failed = exc
    publish(run_dir, csv_path, cells, args.shuffle, day_draw_caption(args.shuffle, overrides))
    if failed is not None:
        print(f"error: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
