"""Power-grid case study, version 2 (the ``full`` preset): IEEE-13 with PV and batteries, PJM prices
and load, pvlib PV, every test-day dispatch re-solved in OpenDSS. Perfect foresight, the nominal
(point-forecast) dispatch, ETO-robust, NeuRO (E2E) and NeuRO-GVM, box and PICNN price sets,
α ∈ {0.05, 0.1, 0.2}, three data windows (seed s = data window s = initialisation seed s).

Resumable: the run folder keeps every finished cell (``results.csv``), trained models and
checkpoints; a rerun skips what is done. ``--report-only`` publishes the cells finished so far.
Outputs in ``benchmarks/results/``: ``power_grid_v2.csv`` (every cell's row, with provenance),
``power_grid_v2.md`` (the table, paired per-day CIs against ETO and the nominal dispatch),
``power_grid_v2_*.png`` (plots, once the grid is complete).

    OMP_NUM_THREADS=1 python benchmarks/power_grid_case_study.py [--workers 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import pandas as pd

from tbro.io import atomic_write_csv, atomic_write_text
from tbro_domains.power_grid.domain import PowerGridDomain
from tbro_domains.power_grid.report import case_table, paired_tables

RESULTS = Path(__file__).resolve().parent / "results"
NAME = "power_grid_v2"


def publish(domain: PowerGridDomain, run_dir: Path, elapsed: float | None) -> None:
    """The finished cells' rows, the case-study table and the paired tables, in results/."""
    rows = pd.read_csv(run_dir / "results.csv")
    atomic_write_csv(RESULTS / f"{NAME}.csv", rows)
    table, md = case_table(rows, domain.config.task_scale)
    paired = paired_tables(run_dir, rows)
    commits = sorted(set(rows["commit"].astype(str))) if "commit" in rows else []
    head = (f"# Power-grid case study v2 ({len(rows)} cells"
            + (f", {elapsed / 60:.0f} min" if elapsed else "") + ")\n\n"
            f"`OMP_NUM_THREADS=1 python benchmarks/power_grid_case_study.py` — commit "
            f"{', '.join(commits)}, code_hash {', '.join(sorted(set(rows['code_hash'])))}. "
            "Means ± s.d. over data windows (seeds); realised cost = battery energy bill + "
            "violation penalty from the OpenDSS re-solve + regulariser; regret against perfect "
            "foresight of the same window.\n\n")
    atomic_write_text(RESULTS / f"{NAME}.md", head + md + "\n\n## Paired per-day differences\n\n"
                      + paired + "\n")
    for png in ("bands", "dispatch", "cost_vs_violation"):
        if (run_dir / f"{png}.png").exists():
            shutil.copyfile(run_dir / f"{png}.png", RESULTS / f"{NAME}_{png}.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "runs" / NAME))
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    domain = PowerGridDomain.from_preset("full")
    run_dir = Path(args.out)
    t0 = time.perf_counter()
    if not args.report_only:
        domain.run(run_dir, progress=False, executor="process" if args.workers > 1 else "inline",
                   workers=args.workers, threads=1)
    publish(domain, run_dir, None if args.report_only else time.perf_counter() - t0)
    print(f"published {NAME} from {run_dir}")


if __name__ == "__main__":
    main()
