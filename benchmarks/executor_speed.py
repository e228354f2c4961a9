"""Wall time of one 16-cell grid through each executor: in-process, process pool and Ray, with 1
and 2 workers, side by side in one run (the speed-up is the 1-worker / 2-worker ratio).

The grid is the example newsvendor domain: 2 seeds x 2 sets (box, ellipsoid) x 2 alphas x
(ETO, E2E) = 16 result cells plus 4 ETO trainings; every job runs with one torch thread. Each
configuration runs into a fresh folder; the script also checks that every configuration wrote
byte-identical ``results.csv`` files.

    python benchmarks/executor_speed.py            # -> benchmarks/results/executor_speed.{json,md}
    python benchmarks/executor_speed.py --no-ray   # without the Ray rows
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "examples"))

from newsvendor import Newsvendor  # noqa: E402

from tbro.executors import cpu_count  # noqa: E402
from tbro.io import atomic_write_json, atomic_write_text  # noqa: E402
from tbro.provenance import provenance  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
GRID = {"seeds": (0, 1), "sets": ("box", "ellipsoid"), "alphas": (0.1, 0.2),
        "methods": ("eto", "e2e"), "n_samples": 1200, "epochs": 15, "e2e_epochs": 3}


def run_one(executor: str, workers: int, root: Path) -> tuple[float, str]:
    out = root / f"{executor}-{workers}"
    shutil.rmtree(out, ignore_errors=True)
    domain = Newsvendor.from_preset("quick", GRID)
    t0 = time.perf_counter()
    domain.run(out, progress=False, executor=executor, workers=workers, threads=1)
    return time.perf_counter() - t0, (out / "results.csv").read_text()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--no-ray", action="store_true", help="skip the Ray executor")
    p.add_argument("--name", default="executor_speed")
    args = p.parse_args(argv)
    configs = [("inline", 1), ("process", 1), ("process", 2)]
    if not args.no_ray and importlib.util.find_spec("ray") is not None:
        configs += [("ray", 1), ("ray", 2)]
    rows, outputs = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for executor, workers in configs:
            seconds, csv = run_one(executor, workers, Path(tmp))
            outputs[(executor, workers)] = csv
            rows.append({"executor": executor, "workers": workers, "wall_s": round(seconds, 2)})
            print(f"{executor:8s} workers={workers}: {seconds:7.1f} s", flush=True)
    ref = outputs[("inline", 1)]
    identical = all(v == ref for v in outputs.values())
    by = {(r["executor"], r["workers"]): r["wall_s"] for r in rows}
    ratios = {e: round(by[(e, 1)] / by[(e, 2)], 2) for e in ("process", "ray") if (e, 2) in by}
    prov = provenance({"grid": GRID, "configs": configs})
    out = {"grid": GRID, "cells": 16, "eto_trainings": 4, "cpus": cpu_count(), "rows": rows,
           "speedup_2_vs_1_workers": ratios, "results_identical": identical, **prov}
    atomic_write_json(RESULTS / f"{args.name}.json", out)
    lines = [f"# Executors: one 16-cell grid (newsvendor, {cpu_count()} CPUs)", "",
             "`python benchmarks/executor_speed.py` — 2 seeds x 2 sets x 2 alphas x (ETO, E2E); "
             "one torch thread per job; fresh run folder per row.", "",
             "| executor | workers | wall (s) |", "|---|---|---|"]
    lines += [f"| {r['executor']} | {r['workers']} | {r['wall_s']:.1f} |" for r in rows]
    lines += ["", "Speed-up, 1 worker / 2 workers: "
              + ", ".join(f"{e} {v:.2f}x" for e, v in ratios.items()) + ".",
              f"All configurations wrote byte-identical results.csv: {identical}.", "",
              f"commit {prov['commit']}, code {prov['code_hash']}"]
    atomic_write_text(RESULTS / f"{args.name}.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
