"""Small QPs through the ``qp`` backend: PIQP's dense interface vs the sparse one, side by side.

The planner's smoothed game (NeuRO's update, ``backend="qp"``, ρ = 0.1) is a QP of about a
hundred variables, solved once per batch member; there, building the SciPy matrices of every
member (canonical ``[A | b]`` values → CSC, slicing, the smoothing's identity, ``triu``, the
KKT ``bmat``) costs as much as the interior-point solve. ``solver_args={"dense": True}`` builds
dense arrays from precomputed indices, solves with ``piqp.DenseSolver`` and differentiates with
a dense LU of the same regularised KKT system (:class:`tbro.layers.qp_backend.DenseKKTSystem`);
``"auto"`` (the default) does so when the constraint matrix has at most
:data:`~tbro.layers.qp_backend.DENSE_AUTO_MAX_ENTRIES` entries.

For each case, both paths solve the *identical* batch, the repetitions interleaved (sparse,
dense, sparse, …) so that both see the same machine; reported: median milliseconds per member
of the forward and of forward + backward (the value's and the action distribution's gradient
w.r.t. the PICNN's parameters), their ratio, and the largest differences between the two paths'
plans, values and gradients.

    OMP_NUM_THREADS=1 python benchmarks/layer_speed_small_qp.py [--batch 64] [--reps 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

import tbro  # noqa: E402
from tbro.io import atomic_write_text  # noqa: E402
from tbro.provenance import git_commit  # noqa: E402
from tbro_domains.navigation.path_library import PathLibrary  # noqa: E402
from tbro_domains.navigation.planner import SearchPlanner  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
#: (name, E, τ, targets): S-MON (current target) and U-MON (two targets) at the paper's scale
CASES = [("planner S-MON, (E, tau) = (3, 4)", 3, 4, 1), ("planner U-MON, (E, tau) = (3, 4)", 3, 4, 2),
         ("planner S-MON, (E, tau) = (3, 6)", 3, 6, 1)]


def instance(lib: PathLibrary, n: int, batch: int, seed: int, hidden: int = 16
             ) -> tuple[tbro.PICNN, torch.Tensor, torch.Tensor]:
    """A PICNN over location distributions and sets ``{m : g(x, m) ≤ g(x, m0) + 0.01}`` around
    random distributions m0 (non-empty), as in ``tests/domains/navigation/test_planner.py``."""
    torch.manual_seed(seed)
    net = tbro.PICNN(x_dim=3, y_dim=lib.V, hidden=hidden, n_layers=2).double()
    x = torch.randn(batch * n, 3, dtype=torch.float64)
    m0 = torch.softmax(3 * torch.randn(batch * n, lib.V, dtype=torch.float64), -1)
    with torch.no_grad():
        q = net(x, m0) + 1e-2
    return net, x, q


def run_once(planner: SearchPlanner, net: tbro.PICNN, x: torch.Tensor, q: torch.Tensor,
             batch: int, n: int) -> tuple[float, float, dict[str, object]]:
    """(forward seconds, forward + backward seconds, outputs) of one batch."""
    params = [p for p in net.parameters() if p.requires_grad]
    weights = torch.linspace(0.0, 1.0, 4, dtype=torch.float64)
    t0 = time.perf_counter()
    lift = net.lift(x, q)
    A, b = lift.A.view(batch, n, *lift.A.shape[1:]), lift.b.view(batch, n, -1)
    plan = planner(A, b)
    loss = (plan.action_probs() @ weights).sum() + plan.value.sum()
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    t2 = time.perf_counter()
    if not bool(plan.ok.all()):
        raise RuntimeError(f"unsolved members: {planner.last_failures[:3]}")
    out = {"lam": plan.lam.detach(), "value": plan.value.detach(),
           "grads": [g for g in grads if g is not None]}
    with torch.no_grad():  # the forward alone, without the graph the backward needs
        t3 = time.perf_counter()
        lift = net.lift(x, q)
        planner(lift.A.view(batch, n, *lift.A.shape[1:]), lift.b.view(batch, n, -1))
        t4 = time.perf_counter()
    return t4 - t3, t2 - t0, out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--out", type=Path, default=RESULTS / "layer_speed_small_qp")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for name, E, tau, n in CASES:
        lib = PathLibrary(E, tau)
        net, x, q = instance(lib, n, a.batch, seed=3)
        planners = {d: SearchPlanner.from_picnn(lib, net, backend="qp", temperature=0.1,
                                                solver_args={"dense": d}) for d in (False, True)}
        canon = planners[False].game(n).layer.backend.canon
        times: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
        outs = {}
        for _ in range(a.reps + 1):  # the first round warms up both (discarded)
            for d in (False, True):
                fwd, both, outs[d] = run_once(planners[d], net, x, q, a.batch, n)
                times[d].append((fwd, both))
        med = {d: (statistics.median(t[0] for t in times[d][1:]),
                   statistics.median(t[1] for t in times[d][1:])) for d in times}
        gs, gd = outs[False]["grads"], outs[True]["grads"]
        rows.append({
            "case": name, "n_vars": canon.n, "n_rows": canon.m, "batch": a.batch,
            "sparse_fwd_ms": 1e3 * med[False][0] / a.batch,
            "dense_fwd_ms": 1e3 * med[True][0] / a.batch,
            "fwd_ratio": med[False][0] / med[True][0],
            "sparse_fwd_bwd_ms": 1e3 * med[False][1] / a.batch,
            "dense_fwd_bwd_ms": 1e3 * med[True][1] / a.batch,
            "fwd_bwd_ratio": med[False][1] / med[True][1],
            "max_abs_diff_plan": float((outs[False]["lam"] - outs[True]["lam"]).abs().max()),
            "max_abs_diff_value": float((outs[False]["value"] - outs[True]["value"]).abs().max()),
            "max_rel_diff_grad": max(float((u - v).abs().max() / (u.abs().max() + 1e-300))
                                     for u, v in zip(gs, gd, strict=True)),
        })
        print(rows[-1], flush=True)
    meta = {"commit": git_commit(), "torch": torch.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "machine": platform.machine(),
            "threads": torch.get_num_threads(), "reps": a.reps}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out.with_suffix(".json"),
                              json.dumps({"meta": meta, "rows": rows}, indent=2))
    lines = [f"Small QPs through the qp backend: PIQP dense vs sparse, {a.batch} members, median "
             f"of {a.reps} interleaved repetitions, ms per member (commit {meta['commit']}, "
             f"torch {meta['torch']}, 1 thread).", "",
             "| case | vars × rows | fwd sparse | fwd dense | ratio | fwd+bwd sparse | "
             "fwd+bwd dense | ratio | max diff plan / value / grad (rel) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['n_vars']} × {r['n_rows']} | {r['sparse_fwd_ms']:.2f} "
                     f"| {r['dense_fwd_ms']:.2f} | {r['fwd_ratio']:.2f}× | "
                     f"{r['sparse_fwd_bwd_ms']:.2f} | {r['dense_fwd_bwd_ms']:.2f} | "
                     f"{r['fwd_bwd_ratio']:.2f}× | {r['max_abs_diff_plan']:.1e} / "
                     f"{r['max_abs_diff_value']:.1e} / {r['max_rel_diff_grad']:.1e} |")
    atomic_write_text(a.out.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
