"""The batched dense backend against the sparse ``qp`` backend, on the project's real layers.

Problems: NeuRO's smoothed search game (``SearchPlanner`` LP with ½ρ‖λ‖², E = 3, τ = 4, a
PICNN with hidden 16, one and two targets) and the storage PICNN layer (battery QP over a
24-hour price set, PICNN hidden 64 as selected on validation). For each problem and batch size
the forward and forward+backward wall time of both backends are measured alternately within
each repeat (median of ``--repeats``), 1 thread, with the ratio ``qp / dense`` (> 1: dense is
faster), and the largest difference of their solutions and of their gradients with respect to
the set's ``(A, b)`` on the lift's structural non-zeros. Writes
``benchmarks/results/layer_speed_dense.json`` and ``.md``. Usage::

    OMP_NUM_THREADS=1 python benchmarks/layer_speed_dense.py [--repeats 3] [--device cpu]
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

import torch  # noqa: E402

import tbro  # noqa: E402
from tbro.io import atomic_write_json, atomic_write_text  # noqa: E402
from tbro.provenance import provenance  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def planner_case(n_targets: int, batch: int) -> tuple[Any, list[torch.Tensor], list[int]]:
    """The smoothed game of NeuRO's update: (problem, parameter tensors, indices of (A, b))."""
    from tbro_domains.navigation.agents.neuro import NeuroConfig
    from tbro_domains.navigation.planner import SearchPlanner

    torch.manual_seed(0)
    nc = NeuroConfig()
    lib = nc.library()
    net = tbro.PICNN(24, lib.V, hidden=nc.picnn_hidden, n_layers=nc.picnn_layers).double()
    x = torch.randn(batch * n_targets, 24, dtype=torch.float64)
    eye = torch.eye(lib.V, dtype=torch.float64)
    with torch.no_grad():
        g = net(x.repeat_interleave(lib.V, 0), eye.repeat(batch * n_targets, 1)).view(-1, lib.V)
        lift = net.lift(x, g.median(1).values)
    planner = SearchPlanner.from_picnn(lib, net, backend="qp", temperature=nc.temperature)
    game = planner.game(n_targets)
    A = lift.A.view(batch, n_targets, *lift.A.shape[1:])
    b = lift.b.view(batch, n_targets, -1)
    tensors: list[torch.Tensor] = []
    for i in range(n_targets):
        tensors += [A[:, i].contiguous(), b[:, i].contiguous()]
    blocked = (torch.rand(batch, lib.V) < 0.2).double()
    tensors.append(planner.costs(batch, blocked, torch.float64))
    return (game.robust.problem, game.robust.parameters, [game.lam]), tensors, [0, 1]


def storage_case(batch: int) -> tuple[Any, list[torch.Tensor], list[int]]:
    """The storage PICNN layer (hidden 64, ε = 0.002) on random features."""
    from tbro_domains.storage.robust import battery_nominal

    torch.manual_seed(0)
    nom = battery_nominal()
    net = tbro.PICNN(32, 24, hidden=64, n_layers=2, eps=0.002).double()
    x = torch.randn(batch, 32, dtype=torch.float64)
    with torch.no_grad():
        lift = net.lift(x, net(x, torch.full((batch, 24), 40.0, dtype=torch.float64)) + 1.0)
    uset = tbro.PICNNSet(24, lift.n_rows, lift.n_aux, lower=0.0, upper=1000.0)
    rp = tbro.robust_counterpart(nom.problem, [nom.uncertain], [uset])
    return (rp.problem, rp.parameters, nom.variables), [lift.A, lift.b], [0, 1]


def timed(fn: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def measure(name: str, case: tuple[Any, list[torch.Tensor], list[int]], repeats: int,
            device: str) -> dict[str, Any]:
    (problem, params, variables), tensors, grad_idx = case
    tensors = [t.to(device) for t in tensors]
    layers = {be: tbro.RobustLayer(problem, params, variables, backend=be) for be in ("qp", "dense")}
    times: dict[str, dict[str, list[float]]] = {be: {"forward": [], "backward": []}
                                                for be in layers}
    outs: dict[str, Any] = {}
    for _ in range(repeats):
        for be, layer in layers.items():
            leaves = [t.clone().requires_grad_(i in grad_idx) for i, t in enumerate(tensors)]
            with torch.no_grad():
                times[be]["forward"].append(timed(lambda layer=layer, leaves=leaves:
                                                  layer(*leaves)))
            res: dict[str, Any] = {}

            def both(layer=layer, leaves=leaves, res=res) -> None:
                out = layer(*leaves)
                loss = out.value.sum() + sum(s.sum() for s in out.solution)
                res["grads"] = torch.autograd.grad(loss, [leaves[i] for i in grad_idx])
                res["out"] = out

            times[be]["backward"].append(timed(both))
            outs[be] = res
    mask = tensors[grad_idx[0]] != 0
    sol_diff = max(float((a - b).abs().max()) for a, b in
                   zip(outs["qp"]["out"].solution, outs["dense"]["out"].solution, strict=True))
    gA = (outs["qp"]["grads"][0] - outs["dense"]["grads"][0]).abs()[mask].max()
    gb = (outs["qp"]["grads"][1] - outs["dense"]["grads"][1]).abs().max()
    med = {be: {k: statistics.median(v) for k, v in d.items()} for be, d in times.items()}
    batch = tensors[0].shape[0]
    return {
        "problem": name, "batch": batch,
        "canonical_n": layers["qp"].backend.canon.n, "canonical_m": layers["qp"].backend.canon.m,
        "qp_forward_s": med["qp"]["forward"], "dense_forward_s": med["dense"]["forward"],
        "qp_forward_backward_s": med["qp"]["backward"],
        "dense_forward_backward_s": med["dense"]["backward"],
        "forward_ratio": med["qp"]["forward"] / med["dense"]["forward"],
        "forward_backward_ratio": med["qp"]["backward"] / med["dense"]["backward"],
        "ok_qp": bool(outs["qp"]["out"].ok.all()), "ok_dense": bool(outs["dense"]["out"].ok.all()),
        "max_solution_diff": sol_diff, "max_grad_A_diff_nonzeros": float(gA),
        "max_grad_b_diff": float(gb),
        "dense_iterations_max": int(layers["dense"].backend.last_iterations.max()),
    }


def markdown(rows: list[dict[str, Any]], prov: dict[str, Any], device: str) -> str:
    lines = [
        f"Batched dense backend vs the sparse `qp` backend, {device}, 1 thread, median of "
        "alternated repeats; ratio = qp time / dense time (> 1: dense faster).",
        "",
        "| problem | batch | canonical n × m | qp fwd (s) | dense fwd (s) | fwd ratio | "
        "qp fwd+bwd (s) | dense fwd+bwd (s) | fwd+bwd ratio | max sol. diff | max grad diff |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['problem']} | {r['batch']} | {r['canonical_n']} × {r['canonical_m']} | "
            f"{r['qp_forward_s']:.3f} | {r['dense_forward_s']:.3f} | {r['forward_ratio']:.2f} | "
            f"{r['qp_forward_backward_s']:.3f} | {r['dense_forward_backward_s']:.3f} | "
            f"{r['forward_backward_ratio']:.2f} | {r['max_solution_diff']:.1e} | "
            f"{max(r['max_grad_A_diff_nonzeros'], r['max_grad_b_diff']):.1e} |")
    lines += ["", f"commit {prov['commit']}, code_hash {prov['code_hash']}", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=RESULTS / "layer_speed_dense.json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    cases = [(f"planner, {n} target(s)", lambda n=n, B=B: planner_case(n, B))
             for n in (1, 2) for B in (16, 256)]
    cases += [("storage PICNN (hidden 64)", lambda B=B: storage_case(B)) for B in (16,)]
    rows = []
    for name, make in cases:
        row = measure(name, make(), a.repeats, a.device)
        print(row, flush=True)
        rows.append(row)
    prov = provenance({"repeats": a.repeats, "device": a.device})
    atomic_write_json(a.out, {"provenance": prov, "rows": rows})
    atomic_write_text(a.out.with_suffix(".md"), markdown(rows, prov, a.device))
    print(markdown(rows, prov, a.device))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
