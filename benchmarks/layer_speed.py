"""RobustLayer speed and gradient accuracy: the default backend against cvxpylayers, same run.

Problems: the storage PICNN layer, the feeder box and PICNN layers (``tbro_domains.power_grid.
layer_cases``), the newsvendor box layer (``examples/newsvendor.py``'s problem) and a synthetic
LP / QP family (n = 100, 500, 2000). For each problem and batch size (1 / 16 / 64) the forward and
forward+backward time per instance of

- ``tbro``: ``RobustLayer(backend="auto")`` — QP backend (Clarabel + KKT adjoint) for all of these,
- ``cvxpylayers``: a raw ``cvxpylayers.torch.CvxpyLayer`` on the epigraph problem with the solver
  arguments tbro used before (SCS at 1e-7, diffcp's default LSQR adjoint),

alternated within each repeat (median of ``--repeats`` ≥ 5), 1 thread, with their ratio. Then the
gradient accuracy of each backend (and cvxpylayers with ``mode="dense"``) against central finite
differences at tight tolerance, along the smooth paths of ``LayerCase``. Writes
``benchmarks/results/layer_speed.json`` and ``.md``. Usage::

    OMP_NUM_THREADS=1 python benchmarks/layer_speed.py [--repeats 5] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cvxpy as cp  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import tbro  # noqa: E402
from tbro.io import atomic_write_json, atomic_write_text  # noqa: E402
from tbro_domains.power_grid.layer_cases import CASES, LayerCase, _line, _weights  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
# one thread for both (diffcp's batch solve otherwise uses a thread pool over every core)
ONE_THREAD = {"n_jobs_forward": 1, "n_jobs_backward": 1}
OLD_ARGS = {"solve_method": "SCS", "eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 50000,
            **ONE_THREAD}
DENSE_ARGS = {"solve_method": "SCS", "eps_abs": 1e-10, "eps_rel": 1e-10, "max_iters": 200000,
              "mode": "dense", **ONE_THREAD}


# ----------------------------------------------------------------------------------- problems
def newsvendor_case(batch: int, seed: int = 0) -> LayerCase:
    """The example domain's robust newsvendor over a box demand set (3 products)."""
    n = 3
    cost, back, hold = np.array([1.0, 1.5, 0.8]), np.array([4.0, 5.0, 3.0]), np.full(3, 0.5)
    z, t, d = cp.Variable(n, nonneg=True), cp.Variable(n), cp.Parameter(n, name="demand")
    prob = cp.Problem(cp.Minimize(cost @ z + cp.sum(t) + 0.01 * cp.sum_squares(z)),
                      [t >= cp.multiply(back, d - z), t >= cp.multiply(hold, z - d)])
    rp = tbro.robust_counterpart(prob, d, tbro.BoxSet(n))
    rng = np.random.default_rng(seed)
    path = _line((torch.tensor(3 + rng.random((batch, n))),
                  torch.tensor(0.2 + 0.5 * rng.random((batch, n)))), rng)
    return LayerCase("newsvendor_box", lambda **kw: tbro.RobustLayer.from_robust(rp, [z], **kw),
                     tuple(t.detach() for t in path(0.0)), _weights([z], batch, seed + 1), path)


def synthetic_case(n: int, quadratic: bool, batch: int, seed: int = 0) -> LayerCase:
    """``min cᵀx (+ 0.05‖x‖²) s.t. Gx ≤ h, 1ᵀx = n/4, 0 ≤ x ≤ 1`` with sparse constant G
    (m = n/2 rows, 5 % dense) and parameters c, h."""
    rng = np.random.default_rng(seed)
    m = n // 2
    g_mat = (rng.random((m, n)) < 0.05) * rng.normal(size=(m, n))
    x, c, h = cp.Variable(n), cp.Parameter(n, name="c"), cp.Parameter(m, name="h")
    obj = c @ x + (0.05 * cp.sum_squares(x) if quadratic else 0)
    prob = cp.Problem(cp.Minimize(obj), [g_mat @ x <= h, cp.sum(x) == n / 4, x >= 0, x <= 1])
    path = _line((torch.tensor(rng.normal(size=(batch, n))),
                  torch.tensor(1.0 + rng.random((batch, m)))), rng)
    kind = "qp" if quadratic else "lp"
    return LayerCase(f"synthetic_{kind}_n{n}",
                     lambda **kw: tbro.RobustLayer(prob, [c, h], [x], **kw),
                     tuple(t.detach() for t in path(0.0)), _weights([x], batch, seed + 1), path)


def make_case(name: str, batch: int) -> LayerCase:
    if name in CASES:
        return CASES[name](batch=batch, seed=3 if name == "grid_picnn" else 0)
    if name == "newsvendor_box":
        return newsvendor_case(batch)
    kind, size = name.split("_")[1], int(name.split("_n")[1])
    return synthetic_case(size, kind == "qp", batch)


def raw_cvxpylayer(layer: tbro.RobustLayer) -> Callable[..., tuple[torch.Tensor, ...]]:
    """cvxpylayers on the epigraph problem, as tbro's layer worked before the QP backend."""
    from cvxpylayers.torch import CvxpyLayer

    tau = cp.Variable()
    prob = layer.problem
    epi = cp.Problem(cp.Minimize(tau), [*prob.constraints, prob.objective.expr <= tau])
    return CvxpyLayer(epi, parameters=layer.parameters_, variables=[*layer.variables_, tau])


# ------------------------------------------------------------------------------------- timing
def _call(impl: str, obj: Any, ins: tuple[torch.Tensor, ...], grad: bool, case: LayerCase,
          args: dict[str, Any]) -> None:
    leaves = [t.clone().requires_grad_(grad) for t in ins]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if impl == "tbro":
            with torch.set_grad_enabled(grad):
                out = obj(*leaves)
                if grad:
                    case.loss(out).backward()
        else:
            a = dict(args)
            if not grad:  # the solve-only path takes neither option
                a.pop("mode", None)
                a.pop("n_jobs_backward", None)
            with torch.set_grad_enabled(grad):
                sols = obj(*leaves, solver_args=a)
                if grad:
                    loss = sols[-1].sum() + sum((w * s).sum() for w, s in
                                                zip(case.weights, sols[:-1], strict=False))
                    loss.backward()


def time_case(name: str, batch: int, repeats: int, full: LayerCase) -> dict[str, Any]:
    """Time the first ``batch`` members of ``full`` (the same instances for every batch size)."""
    case = LayerCase(full.name, full.build, tuple(t[:batch] for t in full.inputs),
                     tuple(w[:batch] for w in full.weights), full.path)
    layer = case.build()
    impls = {"tbro": layer, "cvxpylayers": raw_cvxpylayer(layer)}
    times: dict[tuple[str, str], list[float]] = {(i, m): [] for i in impls for m in ("fwd", "fwdbwd")}
    for impl, obj in impls.items():  # warm-up: first-call set-up is not timed
        _call(impl, obj, case.inputs, True, case, OLD_ARGS)
    for _ in range(repeats):
        for mode in ("fwd", "fwdbwd"):
            for impl, obj in impls.items():  # alternated within each repeat
                t0 = time.perf_counter()
                _call(impl, obj, case.inputs, mode == "fwdbwd", case, OLD_ARGS)
                times[(impl, mode)].append(time.perf_counter() - t0)
    out: dict[str, Any] = {"problem": name, "batch": batch, "backend": layer.backend_name,
                           "n_vars": layer.backend.canon.n, "n_rows": layer.backend.canon.m}
    for (impl, mode), ts in times.items():
        out[f"{impl}_{mode}_ms"] = 1e3 * statistics.median(ts) / batch
    for mode in ("fwd", "fwdbwd"):
        out[f"ratio_{mode}"] = out[f"cvxpylayers_{mode}_ms"] / out[f"tbro_{mode}_ms"]
    return out


# ----------------------------------------------------------------------------------- accuracy
def directional(case: LayerCase, fn: Callable[[tuple[torch.Tensor, ...]], torch.Tensor]) -> float:
    e = torch.zeros((), dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(fn(case.path(e)), [e])
    return float(g)


def accuracy_case(name: str, batch: int = 2) -> dict[str, Any]:
    case = make_case(name, batch)
    layer = case.build()
    raw = raw_cvxpylayer(layer)

    def ours(ins):
        out = layer(*ins)
        if not bool(out.ok.all()):
            raise RuntimeError(f"{name}: {layer.last_failures}")
        return case.loss(out)

    def theirs(args):
        def f(ins):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sols = raw(*ins, solver_args=dict(args))
            return sols[-1].sum() + sum((w * s).sum() for w, s in
                                        zip(case.weights, sols[:-1], strict=False))
        return f

    h = 1e-3 if layer.backend_name == "conic" else 1e-5
    with torch.no_grad():
        fd = (float(ours(case.path(h))) - float(ours(case.path(-h)))) / (2 * h)
        fd10 = (float(ours(case.path(h / 10))) - float(ours(case.path(-h / 10)))) / (2 * h / 10)
    # how far FD itself moves when the step shrinks tenfold: errors below this are FD noise
    out = {"problem": name, "batch": batch, "fd_step": h, "fd": fd,
           "fd_consistency": abs(fd - fd10) / max(abs(fd), 1e-12)}
    for label, fn in (("tbro", ours), ("cvxpylayers_lsqr", theirs(OLD_ARGS)),
                      ("cvxpylayers_dense", theirs(DENSE_ARGS))):
        t0 = time.perf_counter()
        d = directional(case, fn)
        out[f"{label}_dir"] = d
        out[f"{label}_relerr"] = abs(d - fd) / max(abs(fd), 1e-12)
        out[f"{label}_s"] = time.perf_counter() - t0
    return out


# ------------------------------------------------------------------------------------- report
def provenance() -> dict[str, Any]:
    """tbro's row provenance (code hash, commit, versions) plus the machine and thread count."""
    prov = tbro.provenance.provenance()
    return {**prov, **tbro.provenance.versions(), "platform": platform.platform(),
            "threads": torch.get_num_threads(), "cpu_count": os.cpu_count()}


def markdown(speed: list[dict[str, Any]], acc: list[dict[str, Any]], prov: dict[str, Any]) -> str:
    lines = ["# RobustLayer speed and gradient accuracy", "",
             f"`OMP_NUM_THREADS=1 python benchmarks/layer_speed.py` at commit `{prov['commit'][:10]}`"
             f" (torch {prov['torch']}, cvxpy {prov['cvxpy']}, cvxpylayers {prov['cvxpylayers']}, "
             f"diffcp {prov['diffcp']}, clarabel {prov['clarabel']}; {prov['threads']} thread).", "",
             "Per-instance milliseconds, medians of alternated repeats; ratio = cvxpylayers / tbro "
             "(> 1: tbro faster). cvxpylayers runs SCS at 1e-7 with diffcp's default LSQR adjoint, "
             "as tbro did before; tbro runs its default backend.", "",
             "| problem | backend | vars × rows | batch | fwd tbro | fwd cvxpylayers | ratio | "
             "fwd+bwd tbro | fwd+bwd cvxpylayers | ratio |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in speed:
        lines.append(f"| {r['problem']} | {r['backend']} | {r['n_vars']} × {r['n_rows']} | "
                     f"{r['batch']} | {r['tbro_fwd_ms']:.2f} | {r['cvxpylayers_fwd_ms']:.2f} | "
                     f"{r['ratio_fwd']:.1f}× | {r['tbro_fwdbwd_ms']:.2f} | "
                     f"{r['cvxpylayers_fwdbwd_ms']:.2f} | {r['ratio_fwdbwd']:.1f}× |")
    lines += ["", "Gradient accuracy: relative error of the directional derivative of "
              "Σ value + ⟨w, solution⟩ along the case's smooth path, against central finite "
              "differences of the tbro layer (Clarabel at 1e-10; step in the table).", "",
              "The FD limit column is |FD(h) − FD(h/10)| / |FD(h)|: errors below it are FD noise; "
              "where it is large the path crosses active-set changes within the step and the "
              "last column (tbro against cvxpylayers' exact dense adjoint) is the check.",
              "", "| problem | batch | FD step | FD | FD limit | tbro | cvxpylayers LSQR "
              "(old default) | cvxpylayers dense | tbro vs dense |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in acc:
        agree = abs(r["tbro_dir"] - r["cvxpylayers_dense_dir"]) / max(
            abs(r["cvxpylayers_dense_dir"]), 1e-12)
        lines.append(f"| {r['problem']} | {r['batch']} | {r['fd_step']:.0e} | {r['fd']:.6g} | "
                     f"{r['fd_consistency']:.0e} | "
                     f"{r['tbro_relerr']:.1e} | {r['cvxpylayers_lsqr_relerr']:.1e} | "
                     f"{r['cvxpylayers_dense_relerr']:.1e} | {agree:.1e} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="batch 1 and 16 only, n ≤ 500")
    ap.add_argument("--out", type=Path, default=RESULTS / "layer_speed")
    ap.add_argument("--problems", default="", help="comma-separated subset (speed and accuracy), "
                    "e.g. storage_ellipsoid; default: the full list")
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite the markdown table from the JSON and exit")
    a = ap.parse_args(argv)
    if a.report_only:
        d = json.loads(a.out.with_suffix(".json").read_text())
        atomic_write_text(a.out.with_suffix(".md"), markdown(d["speed"], d["accuracy"],
                                                             d["provenance"]))
        return 0
    if a.repeats < 5 and not a.quick:
        ap.error("--repeats must be >= 5 (medians of at least five)")
    torch.set_num_threads(1)
    real = ["storage_picnn", "grid_box", "grid_picnn", "newsvendor_box"]
    synth = [f"synthetic_{k}_n{n}" for n in (100, 500, 2000) for k in ("lp", "qp")]
    batches = (1, 16) if a.quick else (1, 16, 64)
    jobs = [(p, b) for p in real for b in batches]
    # n = 2000: batch 1 only (one fwd+bwd of cvxpylayers takes ≈ 6 s there)
    jobs += [(p, b) for p in synth for b in batches
             if not (a.quick and "n2000" in p) and not (b > 1 and "n2000" in p)]
    acc_names = ["storage_box", "storage_picnn", "grid_box", "grid_picnn", "newsvendor_box",
                 "synthetic_qp_n100", "synthetic_qp_n500", "synthetic_qp_n2000"]
    if a.problems:
        chosen = [p for p in a.problems.split(",") if p]
        jobs = [(p, b) for p in chosen for b in batches if not (b > 1 and "n2000" in p)]
        acc_names = chosen
    speed = []
    full: dict[str, LayerCase] = {}
    for p, b in jobs:
        if p not in full:
            full[p] = make_case(p, max(bb for pp, bb in jobs if pp == p))
        r = time_case(p, b, a.repeats, full[p])
        print(f"{p:24s} B={b:3d}  fwd {r['tbro_fwd_ms']:8.2f} vs {r['cvxpylayers_fwd_ms']:8.2f} ms "
              f"({r['ratio_fwd']:.1f}x)  fwd+bwd {r['tbro_fwdbwd_ms']:8.2f} vs "
              f"{r['cvxpylayers_fwdbwd_ms']:8.2f} ms ({r['ratio_fwdbwd']:.1f}x)", flush=True)
        speed.append(r)
    acc = []
    for p in acc_names:
        r = accuracy_case(p)
        print(f"accuracy {p:20s} fd {r['fd']:.6g}  tbro {r['tbro_relerr']:.1e}  lsqr "
              f"{r['cvxpylayers_lsqr_relerr']:.1e}  dense {r['cvxpylayers_dense_relerr']:.1e}",
              flush=True)
        acc.append(r)
    prov = provenance()
    atomic_write_json(a.out.with_suffix(".json"), {"provenance": prov, "speed": speed,
                                                   "accuracy": acc})
    atomic_write_text(a.out.with_suffix(".md"), markdown(speed, acc, prov))
    print(markdown(speed, acc, prov))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
