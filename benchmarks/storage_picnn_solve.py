"""Why the storage PICNN layer was slow, and the fix: explicit zeros in the canonical data.

The PICNN set's lift enters the robust counterpart as a cvxpy Parameter matrix, so every entry
is a structural non-zero of the canonical ``A`` (9-17 % of it) although the lift's values fill
only 1-2 % — and a sparse solver factorises stored zeros as non-zeros.
``tbro.layers.qp_backend.drop_explicit_zeros`` now removes them per member. For the storage PICNN
layer (robust battery QP over a PICNN price set, random features, 2 layers) at hidden 16 (the
benchmark's set, ε = 0.05) and hidden 64 (the width chosen on validation, ε = 0.002), side by
side in one run, 1 thread, median of ``--repeats`` alternated repeats:

* one member's solve (set-up + solve) by PIQP (the backend's default for this QP) and Clarabel,
  on the canonical data with its stored zeros ("structural") and without ("dropped"), with
  iterations and the objective's deviation; PIQP's dense interface for reference;
* the whole layer, forward + backward (the KKT adjoint) at batch ``--batch``: the backend as it
  was (``drop_explicit_zeros`` replaced by a no-op) against the backend as it is, the ratio, and
  the largest difference of their solutions and gradients.

Writes ``benchmarks/results/storage_picnn_solve.json`` and ``.md``. Usage::

    OMP_NUM_THREADS=1 python benchmarks/storage_picnn_solve.py [--repeats 5] [--batch 16]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import clarabel  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import torch  # noqa: E402

import tbro  # noqa: E402
from tbro.io import atomic_write_json, atomic_write_text  # noqa: E402
from tbro.layers import qp_backend  # noqa: E402
from tbro.provenance import provenance  # noqa: E402
from tbro_domains.power_grid.layer_cases import LayerCase, storage_case  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
WIDTHS = (16, 64)


def storage_layer(hidden: int, batch: int) -> tuple[tbro.RobustLayer, LayerCase]:
    """The storage PICNN layer (``qp`` backend) of ``layer_cases.storage_case``: a random PICNN
    over standardised prices around a daily price shape, mapped exactly to $/MWh."""
    case = storage_case("picnn", batch=batch, seed=0, hidden=hidden)
    return case.build(backend="qp"), case


def member_solvers(layer: tbro.RobustLayer, tensors: tuple[torch.Tensor, ...]
                   ) -> tuple[dict[str, Callable[[], tuple[float, int]]], dict[str, Any]]:
    """One member's solves: ``{label: () -> (objective, iterations)}`` and the data's sizes."""
    be = layer.backend
    canon = be.canon
    pv, qv, av = canon.data([t[:1] for t in tensors])
    p, a, b = canon.matrices(None if pv is None else pv[0].numpy(), av[0].numpy())
    q = np.ascontiguousarray(qv[0, :-1].numpy())
    nz = canon.dims.zero
    _, settings = qp_backend.split_solver_args({}, be.default_solver)
    p0, a0 = p.copy(), a.copy()
    p1, a1 = p.copy(), a.copy()
    qp_backend.drop_explicit_zeros(p1, a1)

    def piqp(pm: sp.csc_matrix, am: sp.csc_matrix) -> Callable[[], tuple[float, int]]:
        def run() -> tuple[float, int]:
            s = qp_backend.piqp_solver(settings)
            s.setup(sp.triu(pm, format="csc"), q, sp.csc_matrix(am[:nz]), b[:nz],
                    sp.csc_matrix(am[nz:]), None, b[nz:])
            s.solve()
            return float(s.result.info.primal_obj), int(s.result.info.iter)
        return run

    def clara(pm: sp.csc_matrix, am: sp.csc_matrix) -> Callable[[], tuple[float, int]]:
        def run() -> tuple[float, int]:
            sol = clarabel.DefaultSolver(
                sp.triu(pm, format="csc"), q, am, b, be._cones,
                qp_backend.clarabel_settings(dict(qp_backend.DEFAULT_CLARABEL_ARGS))).solve()
            return float(sol.obj_val), int(sol.iterations)
        return run

    def piqp_dense() -> tuple[float, int]:
        s = qp_backend.piqp_solver(settings, dense=True)
        s.setup(p0.toarray(), q, np.asfortranarray(a0[:nz].toarray()), b[:nz],
                np.asfortranarray(a0[nz:].toarray()), None, b[nz:])
        s.solve()
        return float(s.result.info.primal_obj), int(s.result.info.iter)

    fns = {"piqp, structural": piqp(p0, a0), "piqp, dropped": piqp(p1, a1),
           "clarabel, structural": clara(p0, a0), "clarabel, dropped": clara(p1, a1),
           "piqp dense": piqp_dense}
    sizes = {"n": int(a.shape[1]), "m": int(a.shape[0]), "A_structural": int(a0.nnz),
             "A_values": int(a1.nnz)}
    return fns, sizes


def layer_pass(layer: tbro.RobustLayer, case: LayerCase
               ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Forward + backward through the layer: ``(solutions, gradients w.r.t. A and b)`` of the
    case's loss (value + a random weighting of the decisions)."""
    leaves = [t.clone().requires_grad_(True) for t in case.inputs]
    out = layer(*leaves)
    if not bool(out.ok.all()):
        raise RuntimeError(f"the layer failed on {int((~out.ok).sum())} members")
    grads = torch.autograd.grad(case.loss(out), leaves)
    return [s.detach() for s in out.solution], list(grads)


def directional_error(layer: tbro.RobustLayer, case: LayerCase, h: float = 1e-5) -> float:
    """Relative error of the layer's directional derivative of the loss along the case's
    smooth path against central finite differences."""
    g, fd = case.directional(layer), case.finite_difference(layer, h)
    return abs(g - fd) / max(abs(fd), 1e-12)


def measure(repeats: int, batch: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    solve_rows, layer_rows = [], []
    keep = qp_backend.drop_explicit_zeros
    for hidden in WIDTHS:
        layer, case = storage_layer(hidden, batch)
        fns, sizes = member_solvers(layer, case.inputs)
        times: dict[str, list[float]] = {k: [] for k in fns}
        res: dict[str, tuple[float, int]] = {}
        lt: dict[str, list[float]] = {"before": [], "after": []}
        outs: dict[str, Any] = {}
        for _ in range(repeats):
            for k, fn in fns.items():
                t0 = time.perf_counter()
                res[k] = fn()
                times[k].append(time.perf_counter() - t0)
            for label in ("before", "after"):
                qp_backend.drop_explicit_zeros = ((lambda *m: None) if label == "before"
                                                  else keep)
                try:
                    t0 = time.perf_counter()
                    outs[label] = layer_pass(layer, case)
                    lt[label].append(time.perf_counter() - t0)
                finally:
                    qp_backend.drop_explicit_zeros = keep
        ref = res["piqp, structural"][0]
        for k in fns:
            ms = 1e3 * statistics.median(times[k])
            solve_rows.append({"hidden": hidden, **sizes, "solver": k, "ms": ms,
                               "iterations": res[k][1], "objective_diff": abs(res[k][0] - ref)})
        (sb, gb), (sa, ga) = outs["before"], outs["after"]
        before, after = statistics.median(lt["before"]), statistics.median(lt["after"])
        layer_rows.append({
            "hidden": hidden, "batch": batch, "before_s": before, "after_s": after,
            "ratio": before / after,
            "max_solution_diff": max(float((x - y).abs().max()) for x, y in zip(sb, sa,
                                                                               strict=True)),
            "max_grad_diff": max(float((x - y).abs().max()) for x, y in zip(gb, ga,
                                                                           strict=True)),
            "max_grad": max(float(g.abs().max()) for g in ga),
            "fd_relerr": directional_error(layer, case),
        })
    return solve_rows, layer_rows


def markdown(solve_rows: list[dict[str, Any]], layer_rows: list[dict[str, Any]],
             prov: dict[str, str], repeats: int) -> str:
    lines = [
        "The storage PICNN layer (`qp` backend): one member's solve with the canonical data's "
        "stored zeros (structural) and without (dropped), set-up + solve, median of "
        f"{repeats} alternated repeats, 1 thread.", "",
        "| PICNN hidden | canonical n × m | A stored / non-zero values | solver | ms | "
        "iterations | |objective − PIQP structural| |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in solve_rows:
        lines.append(
            f"| {r['hidden']} | {r['n']} × {r['m']} | {r['A_structural']:,} / "
            f"{r['A_values']:,} | {r['solver']} | {r['ms']:.1f} | {r['iterations']} | "
            f"{r['objective_diff']:.1e} |")
    lines += ["", "The whole layer, forward + backward, the backend as it was (stored zeros kept) "
              "and as it is (dropped), same run; ratio = before / after:", "",
              "| PICNN hidden | batch | before (s) | after (s) | ratio | max solution diff "
              "| max gradient diff (largest gradient) | directional derivative vs FD, rel. error |",
              "|---|---|---|---|---|---|---|---|"]
    for r in layer_rows:
        lines.append(
            f"| {r['hidden']} | {r['batch']} | {r['before_s']:.3f} | "
            f"{r['after_s']:.3f} | {r['ratio']:.1f}× | {r['max_solution_diff']:.1e} | "
            f"{r['max_grad_diff']:.1e} ({r['max_grad']:.1e}) | {r['fd_relerr']:.1e} |")
    lines += ["", f"commit {prov['commit']}, code_hash {prov['code_hash']}", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--out", type=Path, default=RESULTS / "storage_picnn_solve.json")
    a = p.parse_args(argv)
    if a.repeats < 1 or a.batch < 1:
        raise SystemExit("--repeats and --batch must be >= 1")
    torch.set_num_threads(1)
    solve_rows, layer_rows = measure(a.repeats, a.batch)
    prov = provenance()
    atomic_write_json(a.out, {"solves": solve_rows, "layer": layer_rows, "provenance": prov,
                              "repeats": a.repeats})
    md = markdown(solve_rows, layer_rows, prov, a.repeats)
    atomic_write_text(a.out.with_suffix(".md"), md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
