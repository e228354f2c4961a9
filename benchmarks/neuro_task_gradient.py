"""How much of the PPO surrogates' gradient reaches NeuRO's PICNN, by planner smoothing and
planning grid, same run.

Every arm trains the same NeuRO agent (same seeds, same env, S-MON and U-MON, 11×11 houses) for a
few updates with ``NeuroConfig`` defaults (α = 0.1, ρ = 0.1, τ = 4) except: the smoothing of the
update's planner — ``plan_only`` adds ½ρ‖λ‖² (``planner._Game``, the planner now),
``all_variables`` ½ρ‖·‖² over all of the LP's variables through the layer (nature's certificate
included; the first version) — the planning grid ``(E, cell)`` (E × E planning cells of
``cell`` × ``cell`` env cells around the agent, plus the outside cell; FOUND's success radius 0
planning cells when ``cell > 1``), and whether nature may use the outside cell (DESIGN 4.1) or
the game is played on the grid's cells (``NeuroConfig.outside_in_game=False``). Per update
the trainer logs ``picnn_env_grad`` / ``picnn_task_grad``, the norms of the two surrogates'
gradients restricted to the PICNN; the last rollout gives the fraction of (step, target)
pairs whose true cell is the outside cell. Writes
``benchmarks/results/neuro_task_gradient.json`` and ``.md``. Usage::

    OMP_NUM_THREADS=1 python benchmarks/neuro_task_gradient.py [--updates 8]
    OMP_NUM_THREADS=1 python benchmarks/neuro_task_gradient.py --tasks smon --arms 2 \
        --updates 16 --out benchmarks/results/neuro_task_gradient_long.json
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cvxpy as cp  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import tbro  # noqa: E402
import tbro_domains.navigation.planner as planner_mod  # noqa: E402
from tbro.io import atomic_write_json, atomic_write_text  # noqa: E402
from tbro.provenance import provenance  # noqa: E402
from tbro_domains.navigation.agents import PolicyConfig, PPOConfig  # noqa: E402
from tbro_domains.navigation.agents.neuro import NeuroConfig, NeuroPolicy  # noqa: E402
from tbro_domains.navigation.agents.neuro_trainer import NeuroTrainer  # noqa: E402
from tbro_domains.navigation.train import make_env_factory  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
_PLAN_ONLY_INIT = planner_mod._Game.__init__


def _all_variables_init(self: Any, library: Any, n: int, n_rows: int, n_aux: int, backend: str,
                        temperature: float, solver_args: dict[str, Any]) -> None:
    """The first version's game: the LP unchanged, ½ρ‖·‖² over all its variables (the layer)."""
    K, V = library.K, library.V
    self.lam = cp.Variable(K, nonneg=True, name="plan")
    self.cost = cp.Parameter(K, name="path_cost")
    self.locations = [cp.Parameter(V, name=f"target{i}_location") for i in range(n)]
    z = library.Gamma * np.ones(V) - library.D.T @ self.lam
    objective = sum(z @ m for m in self.locations) + self.cost @ self.lam
    self.nominal = cp.Problem(cp.Minimize(objective), [cp.sum(self.lam) == 1])
    self.sets = [tbro.PICNNSet(V, n_rows, n_aux, simplex=True, name=f"target{i}")
                 for i in range(n)]
    self.robust = tbro.robust_counterpart(self.nominal, self.locations, self.sets)
    self.layer = tbro.RobustLayer(self.robust.problem, self.robust.parameters, [self.lam],
                                  backend=backend, smoothing=temperature, solver_args=solver_args)
    self.belief_rows = [self._belief_constraint(s) for s in self.sets]


#: (name, smoothing, E, cell, outside cell in the game)
ARMS = (("all_variables, E=3 cell=1", "all_variables", 3, 1, True),
        ("plan_only, E=3 cell=1", "plan_only", 3, 1, True),
        ("plan_only, E=5 cell=3", "plan_only", 5, 3, True),
        ("plan_only, E=3 cell=1, in-grid game", "plan_only", 3, 1, False),
        ("plan_only, E=5 cell=3, in-grid game", "plan_only", 5, 3, False))


def run(smoothing: str, E: int, cell: int, outside: bool, task: str, updates: int, seed: int
        ) -> tuple[list[dict[str, float]], float]:
    planner_mod._Game.__init__ = (_PLAN_ONLY_INIT if smoothing == "plan_only"
                                  else _all_variables_init)
    make = make_env_factory("oracleegomap", task, m=2, k=8, split="train", max_steps=200,
                            crop_size=15, env_kwargs={"size": 11, "n_train_layouts": 20,
                                                      "layout_family": "house",
                                                      "privileged_info": True})
    env = make()
    torch.manual_seed(seed)
    nc = NeuroConfig(E=E, cell=cell, outside_in_game=outside,
                     **({"success_radius": 0} if cell > 1 else {}))
    pol = NeuroPolicy(env.observation_space, 4, PolicyConfig(), nc)
    tr = NeuroTrainer(make, pol, PPOConfig(num_envs=8, rollout_len=32), seed=seed,
                      total_updates=updates)
    try:
        rows = tr.train()
        cells = tr.storage.cells[tr.storage.cells >= 0]
        outside = float((cells == E * E).float().mean()) if cells.numel() else float("nan")
    finally:
        tr.close()
        planner_mod._Game.__init__ = _PLAN_ONLY_INIT
    keep = ("update", "picnn_env_grad", "picnn_task_grad", "sets_informative", "calib_q",
            "coverage", "grad_norm")
    return [{k: float(r[k]) for k in keep if k in r} for r in rows], outside


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tasks", default="smon,umon")
    p.add_argument("--arms", default=",".join(str(i) for i in range(len(ARMS))),
                   help="indices into ARMS")
    p.add_argument("--out", type=Path, default=RESULTS / "neuro_task_gradient.json")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    lines = ["| task | smoothing, grid | updates | median ‖∇L_task‖ on the PICNN (after the first "
             "update) | median ‖∇L_env‖ on the PICNN | sets informative | true cell outside |",
             "|---|---|---|---|---|---|---|"]
    arms = [ARMS[int(i)] for i in a.arms.split(",")]
    for task in a.tasks.split(","):
        for arm, smoothing, E, cell, in_game in arms:
            rows, outside = run(smoothing, E, cell, in_game, task, a.updates, a.seed)
            out[f"{task}/{arm}"] = {"rows": rows, "outside_fraction": outside}
            later = rows[1:] or rows  # the first rollout acts with q = inf (no past pairs yet)
            med = {k: statistics.median(r.get(k, float("nan")) for r in later)
                   for k in ("picnn_task_grad", "picnn_env_grad", "sets_informative")}
            print(task, arm, med, flush=True)
            lines.append(f"| {task} | {arm} | {len(rows)} | {med['picnn_task_grad']:.2e} | "
                         f"{med['picnn_env_grad']:.2e} | {med['sets_informative']:.2f} | "
                         f"{outside:.2f} |")
    prov = provenance({"updates": a.updates, "seed": a.seed, "tasks": a.tasks, "arms": a.arms})
    text = ("NeuRO, default NeuroConfig, 8 envs × 32 steps per update, 11×11 houses, m = 2, "
            f"seed {a.seed}; the gradient norms are per minibatch, averaged over the update.\n\n"
            + "\n".join(lines) + f"\n\ncommit {prov['commit']}, code_hash {prov['code_hash']}\n")
    atomic_write_json(a.out, {"provenance": prov, "rows": out})
    atomic_write_text(a.out.with_suffix(".md"), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
