"""Which solver for the QP backend's forward pass: PIQP vs Clarabel vs HiGHS (LPs), same data.

For each problem the canonical data of tbro's QP backend is built once per member and handed to
every solver; the table gives the median solve time per member (including set-up), the iteration
count, and the largest deviation of the solution from PIQP's. HiGHS only takes LPs (P = 0); it is
run with its dual simplex and its interior-point method. Writes
``benchmarks/results/lp_solvers.{json,md}``. Usage::

    OMP_NUM_THREADS=1 python benchmarks/lp_solvers.py [--members 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from layer_speed import make_case, provenance  # noqa: E402

from tbro.io import atomic_write_json, atomic_write_text  # noqa: E402
from tbro.layers.qp_backend import (  # noqa: E402
    DEFAULT_CLARABEL_ARGS,
    DEFAULT_HIGHS_ARGS,
    DEFAULT_PIQP_ARGS,
    clarabel_cones,
    clarabel_settings,
    piqp_solver,
    solve_lp_highs,
)

RESULTS = Path(__file__).resolve().parent / "results"


def solve_highs(q: np.ndarray, a: sp.csc_matrix, b: np.ndarray, nz: int, method: str
                ) -> tuple[np.ndarray, int]:
    """tbro's HiGHS LP path with HiGHS's simplex or interior-point method; (x, iterations)."""
    info: dict[str, int] = {}
    x, _, _, status = solve_lp_highs({**DEFAULT_HIGHS_ARGS, "solver": method}, q, a, b, nz, info)
    if status != "Solved":
        raise RuntimeError(f"HiGHS ({method}): {status}")
    return x, info["simplex" if method == "simplex" else "ipm"]


def run_problem(name: str, members: int) -> dict[str, Any]:
    case = make_case(name, members)
    layer = case.build()
    canon = layer.backend.canon
    p, q, a = canon.data(case.inputs)
    pv = None if p is None else p.detach().numpy()
    qv, av = q.detach().numpy(), a.detach().numpy()
    nz = canon.dims.zero
    is_lp = pv is None or not np.any(pv)
    times: dict[str, list[float]] = {}
    iters: dict[str, list[int]] = {}
    dev: dict[str, float] = {}
    for i in range(members):
        pm, am, bm = canon.matrices(None if pv is None else pv[i], av[i])
        qi = np.ascontiguousarray(qv[i, :-1])
        sols = {}
        t0 = time.perf_counter()
        ps = piqp_solver(DEFAULT_PIQP_ARGS)
        ps.setup(sp.triu(pm, format="csc"), qi, sp.csc_matrix(am[:nz]), bm[:nz],
                 sp.csc_matrix(am[nz:]), None, bm[nz:])
        ps.solve()
        times.setdefault("piqp", []).append(time.perf_counter() - t0)
        iters.setdefault("piqp", []).append(int(ps.result.info.iter))
        sols["piqp"] = np.asarray(ps.result.x)
        t0 = time.perf_counter()
        cs = clarabel.DefaultSolver(sp.triu(pm, format="csc"), qi, am, bm,
                                    clarabel_cones(canon.dims),
                                    clarabel_settings(DEFAULT_CLARABEL_ARGS)).solve()
        times.setdefault("clarabel", []).append(time.perf_counter() - t0)
        iters.setdefault("clarabel", []).append(int(cs.iterations))
        sols["clarabel"] = np.asarray(cs.x)
        if is_lp:
            for method in ("simplex", "ipm"):
                t0 = time.perf_counter()
                x, it = solve_highs(qi, am, bm, nz, method)
                times.setdefault(f"highs_{method}", []).append(time.perf_counter() - t0)
                iters.setdefault(f"highs_{method}", []).append(it)
                sols[f"highs_{method}"] = x
        for k, x in sols.items():
            # compare objective values (LP solutions need not be unique)
            obj = float(qi @ x + 0.5 * x @ (pm @ x))
            ref = float(qi @ sols["piqp"] + 0.5 * sols["piqp"] @ (pm @ sols["piqp"]))
            dev[k] = max(dev.get(k, 0.0), abs(obj - ref) / (1 + abs(ref)))
    return {"problem": name, "lp": is_lp, "n_vars": canon.n, "n_rows": canon.m,
            **{f"{k}_ms": 1e3 * statistics.median(v) for k, v in times.items()},
            **{f"{k}_iters": statistics.median(v) for k, v in iters.items()},
            **{f"{k}_objdev": v for k, v in dev.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=8)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    names = ["synthetic_lp_n100", "synthetic_lp_n500", "synthetic_lp_n2000", "synthetic_qp_n500",
             "storage_picnn", "grid_box", "grid_picnn"]
    rows = []
    for nm in names:
        r = run_problem(nm, a.members if "n2000" not in nm else 2)
        print(r, flush=True)
        rows.append(r)
    prov = provenance()
    atomic_write_json(RESULTS / "lp_solvers.json", {"provenance": prov, "rows": rows})
    solvers = ["piqp", "clarabel", "highs_simplex", "highs_ipm"]
    md = ["# Forward solvers for the QP backend", "",
          f"`OMP_NUM_THREADS=1 python benchmarks/lp_solvers.py` at commit `{prov['commit'][:10]}`: "
          "median ms per member (set-up included), iterations in brackets, and the largest "
          "relative objective deviation from PIQP. HiGHS runs on LPs only.", "",
          "| problem | vars × rows | " + " | ".join(solvers) + " |",
          "|---|---|" + "---|" * len(solvers)]
    for r in rows:
        cells = []
        for s in solvers:
            if f"{s}_ms" in r:
                cells.append(f"{r[f'{s}_ms']:.1f} ({r[f'{s}_iters']:.0f}) dev {r[f'{s}_objdev']:.0e}")
            else:
                cells.append("–")
        md.append(f"| {r['problem']} | {r['n_vars']} × {r['n_rows']} | " + " | ".join(cells) + " |")
    atomic_write_text(RESULTS / "lp_solvers.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
