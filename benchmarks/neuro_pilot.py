"""A first NeuRO-vs-baseline measurement at a small budget, with the decisive ablations.

Issue 12's experiments need NeuRO at the baselines' frame budget (millions of frames); at its
speed on this 2-core machine (20 frames/s planning every step, ~80-100 with ``plan_every=4``)
that is days per run. This pilot trains every arm on the cheapest setting on which the
OracleEgoMap baseline learns (S-MON, m = 1, 11x11 houses, 20 training layouts, lr 1e-3
constant: ``nav_ppo_learning.py``'s ``after`` setup, which reaches training Success 0.4-0.6 at
100k frames and 0.9 at 180-200k) for ``--frames`` frames, then evaluates on unseen ``test``
layouts and on the held-out ``test_family`` (BSP). Arms, otherwise identical (same seeds, same
network, PPO defaults):

- ``oracleegomap``: the baseline (plain PPO on the network's policy);
- ``neuro``: NeuRO (``NeuroConfig`` defaults: λ_b = 0.2, α = 0.1, (E, τ) = (3, 4), GVM) with the
  planner every ``--plan-every`` steps (π_net on the others);
- ``neuro_weighted``: the same with the fixed weighted sum of the two surrogates (0.8 env,
  0.2 task) instead of GVM; ``neuro_env_only``: the environment surrogate alone (task weight
  1e-6) — the planner still acts in the mixture and its gradient reaches the PICNN through the
  mixture's log-probability;
- ``nominal_planner``: the same agent planning against the point forecast (no set), same FOUND
  rule: what the planner's structure adds without robustness;
- ``eto``: the PICNN trained by its prediction loss only (no task gradient through the
  planner): what training the sets for the task adds;
- ``nominal_planner_env_only``, ``eto_env_only``: those two ablations of ``neuro_env_only``;
- ``neuro_realized_gated`` / ``nominal_planner_realized_gated``: ``neuro_realized`` and its
  nominal-planner ablation with ``plan_gate="in_grid"``: a target enters the game only where
  its calibrated set excludes the outside cell (elsewhere the network's policy acts);
- ``neuro_realized_detached``: ``neuro_realized`` with ``detach_features`` (the PICNN's losses
  do not reach the shared GRU); ``neuro_realized_clip``: with ``grad_clip="per_module"`` (the
  network's gradient and NeuRO's own clipped each, not together);
- ``oracleegomap_wfp1``: the baseline with a wrong FOUND costing 1 (MultiON: 0; a correct one
  earns 3): ``nav_found_errors.py`` found that after the first of two goals the trained
  baselines often press FOUND again at the goal just found, which ends the episode for free;
- ``oracleegomap_aux`` / ``oracleegomap_aux_sepclip``: the baseline with auxiliary heads, its
  gradient clipped as one vector or PPO's and the auxiliary losses' parts each
  (``PPOConfig.aux_clip="separate"``);
- ``neuro_realized`` (weighted 0.8 / 0.2) and ``neuro_realized_gvm``: the decision-focused task
  objective (``NeuroConfig.task_objective="realized"``: the plans' realized search cost at the
  true target cells, through the LP) instead of the potential stream's surrogate, which has zero
  advantage with an exact critic; ``nominal_planner_realized``: its nominal-planner ablation;
  ``neuro_realized_cell3``: ``neuro_realized`` on planning cells of 3 x 3 env cells (the 3 x 3
  grid then covers 9 x 9 env cells, so the true target is in the grid, where the realized cost
  depends on the plan, far more often), with FOUND's success radius the agent's own cell.

The seed varies the network initialisation, the env episodes and the action sampling; every
arm sees the same seeds. Cells are resumable (``<out stem>_run/<arm>_seed<S>/`` checkpoints
every chunk; a finished cell is skipped); rows carry commit, code and config hash and versions,
and the script refuses to add rows of other code to the CSV. Paired (same seed) differences
against the baseline are in the table.

    OMP_NUM_THREADS=1 python benchmarks/neuro_pilot.py --seeds 0          # every arm, 100k frames
    python benchmarks/neuro_pilot.py --table-only
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tbro.io import atomic_write_text
from tbro.provenance import provenance
from tbro_domains.navigation.agents import PolicyConfig, PPOConfig
from tbro_domains.navigation.agents.neuro import NeuroConfig
from tbro_domains.navigation.train import METRICS, evaluate_splits, make_env_factory, train_seed

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nav_ppo_learning import add_setting_args, plot_curves, read_rows, run_cells  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
#: arm -> (agent, NeuroConfig overrides or None for the baseline)
ARMS: dict[str, tuple[str, dict[str, Any] | None]] = {
    "oracleegomap": ("oracleegomap", None),
    "neuro": ("neuro", {}),
    # the same agent with the fixed weighted sum (0.8 env, 0.2 task) instead of GVM
    "neuro_weighted": ("neuro", {"aggregator": "weighted"}),
    # ... and with the environment surrogate alone (task stream weight 1e-6): the planner acts
    # in the mixture and the PICNN still learns through the mixture's log-probability
    "neuro_env_only": ("neuro", {"aggregator": "weighted", "weights": (1.0, 1e-6)}),
    "nominal_planner": ("neuro", {"ablation": "nominal_planner"}),
    "eto": ("neuro", {"ablation": "eto"}),
    # the two ablations of the environment-only agent (the task stream carries no signal, see
    # the README): what the robust set adds over the point forecast, and what the task gradient
    # through the planner adds over the prediction loss alone
    "nominal_planner_env_only": ("neuro", {"ablation": "nominal_planner",
                                           "aggregator": "weighted", "weights": (1.0, 1e-6)}),
    "eto_env_only": ("neuro", {"ablation": "eto", "aggregator": "weighted",
                               "weights": (1.0, 1e-6)}),
    # the decision-focused task objective (the plans' realized search cost at the true cells,
    # through the LP) in place of the potential stream's surrogate, weighted 0.8 env / 0.2 task;
    # its nominal-planner ablation (the point forecast trained for the task by the same loss);
    # its ETO ablation is eto_env_only (the realized loss has no gradient under ETO)
    "neuro_realized": ("neuro", {"task_objective": "realized", "aggregator": "weighted"}),
    "neuro_realized_gvm": ("neuro", {"task_objective": "realized"}),
    "nominal_planner_realized": ("neuro", {"task_objective": "realized", "aggregator": "weighted",
                                           "ablation": "nominal_planner"}),
    # the same on planning cells of 3 x 3 env cells (the grid covers 9 x 9 cells of the 15 x 15
    # crop, so the true target is in the grid, and carries a task gradient, far more often);
    # FOUND's success radius is then the agent's own planning cell (the domain's rule)
    "neuro_realized_cell3": ("neuro", {"task_objective": "realized", "aggregator": "weighted",
                                       "cell": 3, "success_radius": 0}),
    # neuro_realized with the planner gated on the sets: only targets whose calibrated set
    # excludes the outside cell enter the game, the network's policy acts on the other steps
    # (NeuroConfig.plan_gate="in_grid"); and its nominal-planner ablation
    "neuro_realized_gated": ("neuro", {"task_objective": "realized", "aggregator": "weighted",
                                       "plan_gate": "in_grid"}),
    # neuro_realized with the PICNN's gradients stopped at the GRU state (detach_features):
    # the prediction and task losses train the PICNN only, the shared trunk learns from PPO
    # and the value heads as the baseline's does
    "neuro_realized_detached": ("neuro", {"task_objective": "realized", "aggregator": "weighted",
                                          "detach_features": True}),
    # neuro_realized with the network's and NeuRO's own gradients clipped each
    # (NeuroConfig.grad_clip="per_module"): the sets' losses no longer shrink the PPO step
    "neuro_realized_clip": ("neuro", {"task_objective": "realized", "aggregator": "weighted",
                                      "grad_clip": "per_module"}),
    "nominal_planner_realized_gated": ("neuro", {"task_objective": "realized",
                                                 "aggregator": "weighted",
                                                 "ablation": "nominal_planner",
                                                 "plan_gate": "in_grid"}),
}
#: the auxiliary-head baseline and its separately clipped variant (``nav_clip_scale.py``: with
#: one clip the auxiliary losses shrink the policy's step)
ARMS["oracleegomap_aux"] = ("oracleegomap_aux", None)
ARMS["oracleegomap_aux_sepclip"] = ("oracleegomap_aux", None)
#: arm -> PPOConfig overrides (entered in the arm's config hash; other arms' hashes unchanged)
PPO_OVERRIDES: dict[str, dict[str, Any]] = {"oracleegomap_aux_sepclip": {"aux_clip": "separate"}}
ARMS["oracleegomap_wfp1"] = ("oracleegomap", None)
#: arm -> MultiON env overrides, training and evaluation (entered in the arm's config hash)
ENV_OVERRIDES: dict[str, dict[str, Any]] = {"oracleegomap_wfp1": {"wrong_found_penalty": 1.0}}
SPLITS = ("test", "test_family")
NEURO_LOG = ("coverage", "calib_q", "picnn_task_grad", "picnn_env_grad", "sets_informative",
             "task_realized")


def setting(args: argparse.Namespace) -> dict[str, Any]:
    """Everything fixed across cells (the config hash covers it plus the arm)."""
    return {"task": args.task, "m": args.m, "k": args.k, "frames": args.frames,
            "size": args.size, "n_train_layouts": args.n_train_layouts,
            "layout_family": args.layout_family, "max_steps": args.max_steps, "lr": args.lr,
            "plan_every": args.plan_every, "eval_episodes": args.eval_episodes}


def run_cell(arm: str, seed: int, args: argparse.Namespace) -> tuple[dict, list[dict]]:
    agent, overrides = ARMS[arm]
    env_args = dict(m=args.m, k=args.k, max_steps=args.max_steps, crop_size=15,
                    env_kwargs={"size": args.size, "n_train_layouts": args.n_train_layouts,
                                "layout_family": args.layout_family,
                                **ENV_OVERRIDES.get(arm, {})})
    make_train = make_env_factory(agent, args.task, split="train", **env_args)
    ppo = PPOConfig(lr=args.lr, linear_decay=False, **PPO_OVERRIDES.get(arm, {}))
    neuro = (None if overrides is None
             else NeuroConfig(plan_every=args.plan_every, **overrides))
    cfg = {**setting(args), "arm": arm, "neuro": overrides}
    if arm in PPO_OVERRIDES:
        cfg["ppo"] = PPO_OVERRIDES[arm]
    if arm in ENV_OVERRIDES:
        cfg["env"] = ENV_OVERRIDES[arm]
    run_dir = args.out.with_name(args.out.stem + "_run") / f"{arm}_seed{seed}"
    t0 = time.perf_counter()
    policy, curve = train_seed(agent, make_train, PolicyConfig(), ppo, args.frames, seed,
                               run_dir=run_dir, meta=cfg, neuro=neuro)
    train_s = time.perf_counter() - t0
    factories = {s: make_env_factory(agent, args.task, split=s, **env_args) for s in SPLITS}
    t0 = time.perf_counter()
    _, summary = evaluate_splits(policy, factories, args.eval_episodes, seed=1000 + seed)
    row: dict[str, Any] = {"arm": arm, "seed": seed, "frames": curve[-1]["frames"],
                           "train_s": round(train_s, 1),
                           "eval_s": round(time.perf_counter() - t0, 1),
                           "median_update_fps": round(float(np.median([r["fps"] for r in curve])),
                                                      1)}
    for split, s in summary.items():
        for k in METRICS:
            row[f"{split}_{k}"] = round(s[f"{k}_mean"], 4)
    last = curve[-10:]
    for k in NEURO_LOG:
        vals = [r[k] for r in last if k in r]
        row[f"last10_{k}"] = float(np.median(vals)) if vals else float("nan")
    row.update(provenance(cfg))
    keep = ("update", "frames", "episodes", "ep_success", "ep_progress", "ep_return", "fps")
    rows = [{"arm": arm, "seed": seed, **{k: r.get(k, float("nan")) for k in keep}}
            for r in curve]
    return row, rows


def paired_interval(diffs: list[float], level: float = 0.95) -> str:
    """Mean of per-seed paired differences with its Student-t interval over seeds (none when
    fewer than two seeds, or when every seed's difference is the same: a zero-width interval
    would claim a certainty that two or three equal values do not give)."""
    from scipy import stats

    v = np.asarray(diffs, dtype=float)
    if len(v) < 2 or np.ptp(v) == 0:
        why = "one seed" if len(v) < 2 else "all seeds equal"
        return f"{v.mean():+.3f} (no interval: {why})"
    half = stats.t.ppf(0.5 + level / 2, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))
    return f"{v.mean():+.3f} [{v.mean() - half:+.3f}, {v.mean() + half:+.3f}]"


def report(args: argparse.Namespace) -> str:
    rows = read_rows(args.out)
    curves = read_rows(args.out.with_name(args.out.stem + "_curves.csv"))
    base = {int(r["seed"]): r for r in rows if r["arm"] == "oracleegomap"}
    lines = ["| split | arm | seeds | frames/s (median update) | Success | SPL | Progress | "
             "PPL | Success − OracleEgoMap, same seed (mean, 95 % t-interval over seeds) | "
             "coverage (last 10 updates) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for split in SPLITS:
        for arm in ARMS:
            rs = [r for r in rows if r["arm"] == arm]
            if not rs:
                continue

            def ms(k: str, rs: list[dict[str, str]] = rs) -> str:
                v = np.array([float(r[k]) for r in rs])
                return f"{v.mean():.3f}" + (f" ± {v.std():.3f}" if len(v) > 1 else "")

            diffs = [float(r[f"{split}_success"]) - float(base[int(r["seed"])][f"{split}_success"])
                     for r in rs if int(r["seed"]) in base and arm != "oracleegomap"]
            d = ", ".join(f"{x:+.3f}" for x in diffs) if diffs else "—"
            if len(diffs) > 1:
                d += f" (mean {paired_interval(diffs)})"
            cov = ms("last10_coverage") if arm != "oracleegomap" else "—"
            lines.append(f"| {split} | {arm} | {len(rs)} | {ms('median_update_fps')} | "
                         f"{ms(f'{split}_success')} | {ms(f'{split}_spl')} | "
                         f"{ms(f'{split}_progress')} | {ms(f'{split}_ppl')} | {d} | {cov} |")
    s = setting(args)
    text = (f"NeuRO pilot: {s['task']} m={s['m']} k={s['k']}, {s['size']}x{s['size']} "
            f"{s['layout_family']} layouts ({s['n_train_layouts']} train), {s['frames']:,} "
            f"frames, lr {s['lr']:g} constant, max_steps {s['max_steps']}, planner every "
            f"{s['plan_every']} steps, {s['eval_episodes']} eval episodes per split (sampled "
            "actions); mean ± std over seeds; per-seed differences in Success against the "
            "baseline of the same seed.\n\n" + "\n".join(lines) + "\n")
    if rows:
        text += (f"\ncommit {', '.join(sorted({r['commit'] for r in rows}))}, code_hash "
                 f"{rows[0]['code_hash']}\n")
    if curves:
        plot_curves(curves, ARMS, "arm", args.frames, 10,
                    f"NeuRO pilot: {args.task.replace('mon', '-MON').upper()} m={args.m}, "
                    f"{args.size}x{args.size} {args.layout_family}s", args.out.with_suffix(".png"))
    return text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--arms", default=",".join(ARMS))
    add_setting_args(p, frames=100_000, eval_episodes=100, out=RESULTS / "neuro_pilot.csv")
    p.add_argument("--plan-every", type=int, default=4)
    args = p.parse_args()
    unknown = set(args.arms.split(",")) - set(ARMS)
    if unknown:
        raise SystemExit(f"--arms: unknown {sorted(unknown)}; choose from {list(ARMS)}")
    torch.set_num_threads(1)
    if not args.table_only:
        run_cells(
            args.out, "arm", args.arms.split(","), [int(s) for s in args.seeds.split(",")],
            lambda arm, seed: run_cell(arm, seed, args),
            lambda row: (f"test success {row['test_success']:.3f} test_family "
                         f"{row['test_family_success']:.3f} ({row['train_s']} s, "
                         f"{row['median_update_fps']} frames/s)"),
            lambda: report(args),
        )
    text = report(args)
    atomic_write_text(args.out.with_suffix(".md"), text)
    print(text)


if __name__ == "__main__":
    main()
