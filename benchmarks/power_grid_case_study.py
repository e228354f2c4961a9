"""Power-grid case study at paper scale (the ``full`` preset): ETO vs NeuRO (weighted 0.8/0.2 and
GVM) with box and PICNN price sets on the 7-node 3-phase LinDistFlow feeder.

Resumable: every (seed, set, method) cell is appended to the run folder's ``results.csv`` as soon
as it is done and skipped on a rerun (trained models are kept in ``models/``). After each
(seed, set) group the table is refreshed in ``benchmarks/results/power_grid_case_study.{csv,json,md}``
(``.csv`` holds the per-cell rows, the others the mean ± std table in physical units).

    python benchmarks/power_grid_case_study.py [--preset full] [--set key=value ...]
    python benchmarks/power_grid_case_study.py --timing     # layer solve times only
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import pandas as pd
import torch

from tbro.config import parse_value
from tbro.experiment import grid
from tbro.io import atomic_write_csv, atomic_write_json, atomic_write_text
from tbro.report import format_paired, paired_differences, write_table
from tbro_domains.power_grid.domain import PowerGridDomain
from tbro_domains.power_grid.report import table6

RESULTS = Path(__file__).resolve().parent / "results"


def publish(domain: PowerGridDomain, run_dir: Path, name: str, elapsed: float) -> None:
    """Copy the per-cell rows and write the physical-units table beside them."""
    rows = pd.read_csv(run_dir / "results.csv")
    order = {(c.seed, c.set, c.method, c.alpha): i for i, c in enumerate(grid(domain.config))}
    rows = rows.iloc[sorted(range(len(rows)), key=lambda i: order.get(
        (int(rows.seed[i]), rows.set[i], rows.method[i], float(rows.alpha[i])), len(order)))]
    rows = rows.reset_index(drop=True)
    atomic_write_csv(RESULTS / f"{name}.csv", rows)
    table, md = table6(rows, domain.price_scale, domain.config.task_scale)
    atomic_write_json(
        RESULTS / f"{name}.json",
        {"config": dataclasses.asdict(domain.config), "elapsed_seconds": elapsed,
         "table": table.to_dict("records")},
    )
    header = (f"# Power-grid case study ({len(rows)} cells, {elapsed / 60:.1f} min so far)\n\n"
              "Task loss: realised cost of the robust dispatch under the true prices ($/day). "
              "Prediction MSE: box midpoint (PICNN: mean head) vs truth.\n\n")
    atomic_write_text(RESULTS / f"{name}.md", header + md + "\n")


def publish_paired(domain: PowerGridDomain, run_dir: Path, name: str) -> None:
    """Paired per-day differences against ETO and against the nominal dispatch, in $/day."""
    rows = pd.read_csv(RESULTS / f"{name}.csv")
    for baseline in ("eto", "nominal"):
        paired = paired_differences(run_dir, rows, baseline, scale=domain.config.task_scale)
        write_table(RESULTS / f"{name}_paired_vs_{baseline}", paired,
                    f"Paired per-day differences of realised cost against {baseline} "
                    f"(test days x seeds; `python benchmarks/power_grid_case_study.py`)\n\n"
                    + format_paired(paired, baseline, "$/day"))


def layer_timing(name: str = "power_grid_layer_timing", repeats: int = 3) -> dict:
    """Forward and forward+backward time of the robust dispatch layers (box, PICNN) per batch
    size, plus the problem size; written to ``benchmarks/results/{name}.{json,md}``."""
    domain = PowerGridDomain.from_preset("quick")
    splits = domain.data(0)
    x, y = splits.test
    out: dict = {"rows": []}
    for kind in ("box", "picnn"):
        layer = domain.layer(kind)
        prob = layer.problem
        torch.manual_seed(0)
        pred = domain.make_predictor(kind)
        for batch in (1, 8, 32):
            xb, yb = x[:batch], y[:batch]
            fwd, both = [], []
            for _ in range(repeats):
                with torch.no_grad():
                    params = pred.set_params(xb, 1.0)
                    t = time.perf_counter()
                    domain.decide(kind, params, xb)
                    fwd.append(time.perf_counter() - t)
                params = pred.set_params(xb, 1.0)
                t = time.perf_counter()
                res = domain.decide(kind, params, xb)
                domain.task_loss(yb, res, xb).sum().backward()
                both.append(time.perf_counter() - t)
            out["rows"].append({
                "set": kind, "batch": batch, "forward_s": min(fwd), "forward_backward_s": min(both),
                "per_problem_forward_backward_s": min(both) / batch,
                "variables": prob.size_metrics.num_scalar_variables,
                "leq_rows": prob.size_metrics.num_scalar_leq_constr,
                "eq_rows": prob.size_metrics.num_scalar_eq_constr,
            })
    df = pd.DataFrame(out["rows"])
    atomic_write_json(RESULTS / f"{name}.json", out)
    md = ["| set | batch | forward (s) | forward+backward (s) | per problem (s) | vars | <= rows |"
          " = rows |", "|---|---|---|---|---|---|---|---|"]
    for _, r in df.iterrows():
        md.append(f"| {r['set']} | {r['batch']} | {r['forward_s']:.3f} | "
                  f"{r['forward_backward_s']:.3f} | {r['per_problem_forward_backward_s']:.3f} | "
                  f"{r['variables']} | {r['leq_rows']} | {r['eq_rows']} |")
    atomic_write_text(RESULTS / f"{name}.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="full")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--name", default="power_grid_case_study")
    ap.add_argument("--timing", action="store_true", help="only time the robust layers")
    ap.add_argument("--report-only", action="store_true",
                    help="republish the tables from the run folder without running anything")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.timing:
        layer_timing()
        return
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = parse_value(value)
    base = PowerGridDomain.from_preset(args.preset, overrides)
    run_dir = RESULTS / f"{args.name}_run"
    RESULTS.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.report_only:
        prev = RESULTS / f"{args.name}.json"
        elapsed = json.loads(prev.read_text())["elapsed_seconds"] if prev.exists() else math.nan
        publish(base, run_dir, args.name, elapsed)
        publish_paired(base, run_dir, args.name)
        print((RESULTS / f"{args.name}.md").read_text())
        return
    for seed in base.config.seeds:
        for kind in base.config.sets:
            cfg = dataclasses.replace(base.config, seeds=(seed,), sets=(kind,))
            domain = PowerGridDomain(cfg)
            domain.run(run_dir, progress=False)
            publish(domain, run_dir, args.name, time.perf_counter() - t0)
            print(f"[{time.perf_counter() - t0:7.0f} s] seed {seed} {kind} done", flush=True)
    # final pass over everything (all cells are done: loads models, writes tables and plots)
    domain = PowerGridDomain(base.config)
    domain.run(run_dir, progress=False)
    publish(domain, run_dir, args.name, time.perf_counter() - t0)
    publish_paired(domain, run_dir, args.name)
    for plot in ("price_band.png", "dispatch.png"):
        if (run_dir / plot).exists():
            shutil.copyfile(run_dir / plot, RESULTS / f"{args.name}_{plot}")
    print((RESULTS / f"{args.name}.md").read_text())


if __name__ == "__main__":
    main()
