"""Speed of the robust search planner: the fast solver vs the builder's LP, side by side in one run.

For every (E, τ) and batch size: one plan's forward (no gradient) and forward + backward (the
value's gradient w.r.t. the sets' lifts), per backend on the *identical* game —

- ``game``: row generation on nature's LP (``tbro_domains.navigation.game_solver``), the default;
- ``qp``: the robust-counterpart builder's LP through ``tbro.RobustLayer`` (HiGHS + KKT adjoint);
- ``cvxpylayers``: the same LP through cvxpylayers (the reference).

``qp`` and ``cvxpylayers`` cells whose estimated time (the batch-1 time × the batch size) exceeds
``--cap`` seconds are skipped, and cvxpylayers is not tried on LPs of more than
:data:`CVXPYLAYERS_MAX_VARS` variables (its dense adjoint is cubic in the size); the table says so.
Rows are saved after every (E, τ) (``<out>.partial.json``) and a rerun resumes from them when the
planner code (``tbro.provenance.code_hash``) is the same.

Instances (seeded): 2 targets, each set ``{m ∈ Δ^V : g(x, m) ≤ g(x, m0) + 0.01}`` around a random
belief m0 (softmax of 2·N(0, 1) over the cells within τ moves, plus 1 % outside), with g a random
PICNN (hidden 32 × 2 layers, float64) plus a linear penalty of 10 on the mass in cells no path can
detect (the outside cell and cells beyond τ moves), so that nature cannot trivially hide every
target where no path looks. Per row: path-library size K, the builder's LP size (variables / rows),
the game solver's LP (columns / rows incl. generated path rows), rounds and active paths.

Then the cost of planning inside PPO: one update of the default PPO config (8 envs × 128 steps)
needs 128 batched plans of 8; it is timed at (5, 4) and (5, 6) cold and with warm starts along an
episode (each step starts from the previous step's path rows and simplex basis; the features
drift by N(0, 0.05²) per step), next to one PPO update of the OracleEgoMap agent measured in the
same run.

    python benchmarks/planner_speed.py [--cap 60] [--batches 1,16,256] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

import tbro
from tbro_domains.navigation.path_library import PathLibrary
from tbro_domains.navigation.planner import SearchPlanner

RESULTS = Path(__file__).resolve().parent / "results"
CONFIGS = [(3, 4), (3, 6), (5, 4), (5, 6), (10, 6), (20, 8)]
N_TARGETS, HIDDEN, MARGIN, PENALTY = 2, 32, 0.01, 10.0


class Instances:
    """The seeded instance generator of one (E, τ): a PICNN and its features."""

    def __init__(self, lib: PathLibrary, seed: int = 0) -> None:
        self.lib = lib
        torch.manual_seed(seed)
        self.net = tbro.PICNN(x_dim=4, y_dim=lib.V, hidden=HIDDEN, n_layers=2).double()
        self.gen = torch.Generator().manual_seed(seed + 1)
        detectable = np.asarray(lib.D.sum(0)).ravel() > 0
        self.hidden_cells = torch.as_tensor(~detectable)
        self.reach = torch.as_tensor(detectable)

    def features(self, batch: int) -> torch.Tensor:
        return torch.randn(batch * N_TARGETS, 4, dtype=torch.float64, generator=self.gen)

    def beliefs(self, batch: int) -> torch.Tensor:
        logits = 2 * torch.randn(batch * N_TARGETS, self.lib.V, dtype=torch.float64,
                                 generator=self.gen)
        logits[:, ~self.reach] = -torch.inf
        m0 = 0.99 * torch.softmax(logits, -1)
        m0[:, self.lib.outside] += 0.01
        return m0

    def lifts(self, x: torch.Tensor, m0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(A, b) of shape (B, n, R, V + aux), (B, n, R) of the penalised score's sets."""
        with torch.no_grad():
            lift = self.net.lift(x, 0.0)
            A, b = lift.A.clone(), lift.b.clone()
            A[:, -1, : self.lib.V] += PENALTY * self.hidden_cells.to(A.dtype)
            score = self.net(x, m0) + PENALTY * (m0 * self.hidden_cells).sum(1)
            b[:, -1] += score + MARGIN
        B = x.shape[0] // N_TARGETS
        return A.view(B, N_TARGETS, *A.shape[1:]), b.view(B, N_TARGETS, -1)


def timed(fn, repeats: int = 3, budget: float = 2.0) -> float:
    """Best of ``repeats`` calls (fewer once ``budget`` seconds are spent): the machine is shared,
    and the minimum is the least disturbed measurement."""
    best, spent = np.inf, 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best, spent = min(best, dt), spent + dt
        if spent > budget:
            break
    return best


#: cvxpylayers differentiates with a dense adjoint (O(n³) in the LP size): measured 18 s for one
#: forward+backward at (10, 6) with 1,649 variables, so larger LPs are not even tried once
CVXPYLAYERS_MAX_VARS = 3000


def run_config(E: int, tau: int, batches: list[int], cap: float, log) -> list[dict]:
    lib = PathLibrary(E, tau)
    inst = Instances(lib)
    bmax = max(batches)
    x = inst.features(bmax)
    A_all, b_all = inst.lifts(x, inst.beliefs(bmax))
    rows = []
    planners: dict[str, SearchPlanner] = {}
    build_s: dict[str, float] = {}
    for backend in ("game", "qp", "cvxpylayers"):
        t0 = time.perf_counter()
        planners[backend] = SearchPlanner.from_picnn(lib, inst.net, backend=backend)
        if backend != "game":
            planners[backend].game(N_TARGETS)
        build_s[backend] = time.perf_counter() - t0
    qp_canon = planners["qp"].game(N_TARGETS).layer.backend.canon
    single: dict[str, float] = {}
    values: dict[str, torch.Tensor] = {}
    for backend, planner in planners.items():
        for B in batches:
            A, b = A_all[:B], b_all[:B]
            row = {"E": E, "tau": tau, "K": lib.K, "V": lib.V, "batch": B, "backend": backend,
                   "lp_vars": qp_canon.n, "lp_rows": qp_canon.m,
                   "build_s": round(build_s[backend], 3)}
            est = single.get(backend, 0.0) * B
            if backend == "cvxpylayers" and qp_canon.n > CVXPYLAYERS_MAX_VARS:
                row.update(skipped=f"LP of {qp_canon.n} variables > {CVXPYLAYERS_MAX_VARS} "
                                   "(dense adjoint)")
                rows.append(row)
                log(f"  {E}x{tau} B={B} {backend}: skipped ({row['skipped']})")
                continue
            if backend != "game" and est > cap:
                row.update(skipped=f"estimated {est:.0f} s > cap {cap:.0f} s")
                rows.append(row)
                log(f"  {E}x{tau} B={B} {backend}: skipped ({row['skipped']})")
                continue
            planner(A[:1], b[:1])  # warm-up (first call allocates)
            fwd = timed(lambda planner=planner, A=A, b=b: planner(A, b))

            def fwd_bwd(planner=planner, A=A, b=b):
                Ar, br = A.clone().requires_grad_(True), b.clone().requires_grad_(True)
                plan = planner(Ar, br)
                torch.nan_to_num(plan.value).sum().backward()

            both = timed(fwd_bwd)
            plan = planner(A, b)
            if B == 1:
                single[backend] = both
            values.setdefault(backend, plan.value.detach())
            row.update(fwd_ms=round(1e3 * fwd, 2), fwd_ms_per_instance=round(1e3 * fwd / B, 3),
                       fwd_bwd_ms=round(1e3 * both, 2),
                       fwd_bwd_ms_per_instance=round(1e3 * both / B, 3),
                       ok=int(plan.ok.sum()),
                       active_paths=float(np.mean([(p > 1e-9).sum() for p in
                                                   plan.lam.detach().numpy()])))
            if backend == "game":
                solver = planner.solver(N_TARGETS)
                row.update(rounds=float(np.mean(solver.last_iterations)),
                           generated_rows=float(np.mean([len(a) for a in planner.last_active])),
                           game_cols=solver.ncol)
            rows.append(row)
            log(f"  {E}x{tau} B={B} {backend}: fwd {row['fwd_ms_per_instance']:.2f} ms/inst, "
                f"fwd+bwd {row['fwd_bwd_ms_per_instance']:.2f} ms/inst")
    # identical LP: the values agree across backends (on the members every backend solved)
    ref = values["game"]
    for backend, v in values.items():
        n = min(len(v), len(ref))
        gap = float(((v[:n] - ref[:n]).abs() / (1 + ref[:n].abs())).max())
        for r in rows:
            if r["backend"] == backend:
                r["max_rel_value_gap_vs_game"] = gap
    return rows


def ppo_update_seconds(updates: int) -> float:
    from tbro_domains.navigation.agents import PolicyConfig, PPOConfig, PPOTrainer
    from tbro_domains.navigation.train import build_policy, make_env_factory

    make = make_env_factory("oracleegomap", "smon", m=2, k=8, split="train", max_steps=250,
                            crop_size=15)
    policy = build_policy("oracleegomap", make, PolicyConfig(), seed=0)
    tr = PPOTrainer(make, policy, PPOConfig(), seed=0, total_updates=updates + 1)
    try:
        tr.train_update()
        total = 0.0
        for _ in range(updates):
            tr.collect()
            t0 = time.perf_counter()
            tr.update()
            total += time.perf_counter() - t0
            tr.update_idx += 1
    finally:
        tr.close()
    return total / updates


def planning_per_update(E: int, tau: int, steps: int, envs: int, warm: bool) -> dict:
    """Plans for one PPO rollout: ``steps`` batched calls of ``envs`` members, features drifting."""
    lib = PathLibrary(E, tau)
    inst = Instances(lib)
    planner = SearchPlanner.from_picnn(lib, inst.net)
    x = inst.features(envs)
    m0 = inst.beliefs(envs)
    prev = None
    rounds = []
    t0 = time.perf_counter()
    for _ in range(steps):
        x = x + 0.05 * torch.randn(x.shape, dtype=x.dtype, generator=inst.gen)
        A, b = inst.lifts(x, m0)
        planner(A, b, warm=prev if warm else None)
        prev = planner.last_warm
        rounds += planner.solver(N_TARGETS).last_iterations
    total = time.perf_counter() - t0
    return {"E": E, "tau": tau, "warm": warm, "plans": steps * envs,
            "seconds": round(total, 3), "ms_per_plan": round(1e3 * total / (steps * envs), 3),
            "mean_rounds": round(float(np.mean(rounds)), 2)}


def fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def markdown(rows: list[dict], ppo_s: float | None, ppo_rows: list[dict], meta: dict) -> str:
    out = ["# Search-planner speed (fast solver vs the builder's LP)", "",
           f"{meta['machine']}; torch {meta['torch']}, 1 thread; commit {meta['commit']}. "
           f"Times are the best of up to 3 calls per cell (fewer past 2 s) after a warm-up; ms "
           f"per instance; load average {meta['load_avg_1min']} at the end (the machine was shared). "
           f"qp / cvxpylayers cells whose estimated time exceeds {meta['cap']:.0f} s are skipped, "
           f"and cvxpylayers is not tried on LPs of more than {CVXPYLAYERS_MAX_VARS} variables "
           f"(dense adjoint). LP vars / rows: the builder's LP (the one qp and cvxpylayers solve); "
           f"rounds, generated rows and active paths (λ > 1e-9): the game solver's means.", "",
           "| E | τ | K | LP vars / rows | B | game fwd | game fwd+bwd | qp fwd | qp fwd+bwd "
           "| cvxpylayers fwd | cvxpylayers fwd+bwd | speed-up fwd+bwd (cvxpylayers / game) "
           "| rounds | gen. rows | active paths |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    key = {(r["E"], r["tau"], r["batch"], r["backend"]): r for r in rows}
    for E, tau, B in sorted({(r["E"], r["tau"], r["batch"]) for r in rows}):
        g, q, c = (key.get((E, tau, B, k), {}) for k in ("game", "qp", "cvxpylayers"))

        def cell(r, f):
            if "skipped" in r:
                return "skipped"
            return f"{r[f]:.2f}" if f in r else "–"

        ratio = (f"{c['fwd_bwd_ms'] / g['fwd_bwd_ms']:.0f}×" if "fwd_bwd_ms" in c
                 and "fwd_bwd_ms" in g else "–")
        out.append(f"| {E} | {tau} | {g['K']} | {g['lp_vars']} / {g['lp_rows']} | {B} "
                   f"| {cell(g, 'fwd_ms_per_instance')} | {cell(g, 'fwd_bwd_ms_per_instance')} "
                   f"| {cell(q, 'fwd_ms_per_instance')} | {cell(q, 'fwd_bwd_ms_per_instance')} "
                   f"| {cell(c, 'fwd_ms_per_instance')} | {cell(c, 'fwd_bwd_ms_per_instance')} "
                   f"| {ratio} | {fmt(g.get('rounds'))} | {fmt(g.get('generated_rows'))} "
                   f"| {fmt(g.get('active_paths'))} |")
    if ppo_rows:
        out += ["", "## Planning inside PPO (one update = 128 steps × 8 envs)", "",
                f"One PPO update (OracleEgoMap, default config, measured in this run): "
                f"**{ppo_s:.2f} s**." if ppo_s else "", "",
                "| E | τ | warm start | plans | planning s / update | ms / plan | mean rounds "
                "| planning / PPO update |", "|---|---|---|---|---|---|---|---|"]
        for r in ppo_rows:
            rel = f"{r['seconds'] / ppo_s:.2f}" if ppo_s else "–"
            out.append(f"| {r['E']} | {r['tau']} | {r['warm']} | {r['plans']} | {r['seconds']} "
                       f"| {r['ms_per_plan']} | {r['mean_rounds']} | {rel} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cap", type=float, default=60.0,
                    help="skip a cvxpylayers cell whose estimated time exceeds this (s)")
    ap.add_argument("--batches", default="1,16,256")
    ap.add_argument("--configs", default=",".join(f"{e}x{t}" for e, t in CONFIGS))
    ap.add_argument("--ppo-updates", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="small grid, no PPO timing (a smoke run)")
    ap.add_argument("--out", default=str(RESULTS / "planner_speed"))
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite the markdown table from the JSON and exit")
    args = ap.parse_args(argv)
    if args.report_only:
        saved = json.loads(Path(args.out).with_suffix(".json").read_text())
        text = markdown(saved["rows"], saved["ppo_update_s"], saved["planning_per_update"],
                        saved["meta"])
        tbro.io.atomic_write_text(Path(args.out).with_suffix(".md"), text)
        print(text)
        return 0
    torch.set_num_threads(1)
    batches = [int(b) for b in args.batches.split(",")]
    configs = [tuple(int(v) for v in c.split("x")) for c in args.configs.split(",")]
    if args.quick:
        batches, configs = [1, 4], [(3, 4)]

    def log(msg: str) -> None:
        print(msg, flush=True)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_suffix(".partial.json")
    code = tbro.provenance.code_hash()
    done: dict[str, list[dict]] = {}
    if partial.exists():
        saved = json.loads(partial.read_text())
        if saved.get("code_hash") == code and saved.get("batches") == batches \
                and saved.get("cap") == args.cap:
            done = saved["configs"]
            log(f"resuming: {sorted(done)} already measured with this code")
    rows: list[dict] = []
    for E, tau in configs:
        key = f"{E}x{tau}"
        if key not in done:
            log(f"(E, τ) = ({E}, {tau})")
            done[key] = run_config(E, tau, batches, args.cap, log)
            tbro.io.atomic_write_text(partial, json.dumps(
                {"code_hash": code, "batches": batches, "cap": args.cap, "configs": done}))
        rows += done[key]
    ppo_s, ppo_rows = None, []
    if not args.quick:
        ppo_s = ppo_update_seconds(args.ppo_updates)
        log(f"PPO update: {ppo_s:.2f} s")
        for E, tau in ((5, 4), (5, 6)):
            for warm in (False, True):
                ppo_rows.append(planning_per_update(E, tau, steps=128, envs=8, warm=warm))
                log(f"  planning {ppo_rows[-1]}")
    meta = {"machine": f"{os.cpu_count()} cores, {platform.machine()}",
            "torch": torch.__version__, "commit": tbro.provenance.git_commit(),
            "cap": args.cap, "python": sys.version.split()[0], "code_hash": code,
            "load_avg_1min": round(os.getloadavg()[0], 2)}
    payload = {"meta": meta, "rows": rows, "ppo_update_s": ppo_s, "planning_per_update": ppo_rows}
    tbro.io.atomic_write_text(out.with_suffix(".json"), json.dumps(payload, indent=1))
    tbro.io.atomic_write_text(out.with_suffix(".md"), markdown(rows, ppo_s, ppo_rows, meta))
    if set(done) >= {f"{E}x{tau}" for E, tau in configs}:
        partial.unlink(missing_ok=True)  # complete: the JSON above holds every row
    print(markdown(rows, ppo_s, ppo_rows, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
