"""``tbro run navigation``: train a MultiON agent (a baseline or NeuRO) with PPO + GRU and
evaluate it.

Run folder layout (every file written atomically; a rerun into the same folder resumes from the
last checkpoint and skips finished seeds)::

    config.json                 the NavigationConfig
    seed_S/checkpoint.pt        trainer state at the last chunk boundary
    seed_S/learning_curve.csv   one row per PPO update (episode metrics, losses, fps)
    seed_S/policy.pt            final network weights
    seed_S/eval_episodes.csv    one row per evaluation episode and split
    seed_S/eval_metrics.json    per-split mean / std of Success, Progress, SPL, PPL
    seed_S/episode.png          a rendered test episode (egocentric RGB, depth, top-down)
    learning_curves.csv         all seeds' curves
    metrics.csv / metrics.json  the table: mean over seeds, std over seeds and over episodes
    summary.md                  the same table in markdown (printed by the CLI)
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import torch
from tqdm.auto import tqdm

import tbro
from tbro.io import atomic_torch_save, atomic_write_csv, atomic_write_json, atomic_write_text
from tbro_domains.navigation.agents import AGENTS, PolicyConfig, PPOConfig
from tbro_domains.navigation.agents.neuro import NeuroConfig
from tbro_domains.navigation.train import (
    METRICS,
    NEURO_AGENT,
    aggregate_seeds,
    evaluate_splits,
    load_checkpoint,
    make_env_factory,
    resolve_device,
    save_episode_render,
    total_updates_for,
    train_seed,
)

EVAL_SPLITS = ("train", "val", "test", "test_family")
#: config keys that do not change training (so they may differ on a resume)
EVAL_ONLY = ("seeds", "eval_splits", "eval_episodes", "eval_deterministic", "render")
#: config keys of the NeuRO agent only (not part of a baseline run's training meta, so the
#: baselines' existing run folders still resume)
NEURO_KEYS = ("task_weight", "alpha", "plan_E", "plan_cell", "plan_tau", "plan_every",
              "plan_temperature", "plan_outside", "planner", "aggregator", "act_planner",
              "ablation", "task_objective", "plan_gate", "grad_clip")


@dataclass(frozen=True)
class NavigationConfig:
    """MultiON experiment: one agent, one task, PPO for ``total_frames`` per seed, evaluation
    on unseen layouts."""

    agent: Literal[
        "nomap", "oraclemap", "oracleegomap", "oracleegomap_aux", "neuro"
    ] = "oracleegomap"
    """Agent: no map, oracle map, oracle egocentric map (+aux losses), or NeuRO (egomap + planner)."""
    task: Literal["smon", "umon"] = "smon"
    """S-MON (find the goals in the given order) or U-MON (in any order)."""
    m: int = 2
    """Goals per episode (1, 2 or 3)."""
    k: int = 8
    """Object categories the goals are drawn from (m ≤ k ≤ 8)."""
    total_frames: int = 16_384
    """PPO training frames per seed."""
    num_envs: int = 16
    """Parallel environments of a PPO rollout."""
    rollout_len: int = 64
    """Steps per environment in each PPO rollout."""
    epochs: int = 2
    """PPO epochs over each rollout."""
    num_minibatches: int = 4
    """PPO minibatches per epoch (whole sequences; must divide ``num_envs``)."""
    lr: float = 2.5e-4
    """Adam learning rate of PPO."""
    lr_decay: bool = True
    """Decay the learning rate linearly to 0 over training."""
    hidden: int = 128
    """Hidden size of the policy's GRU."""
    visual_strides: tuple[int, ...] = (2, 2)
    """Strides of the RGB-D encoder's 3x3 convs (the first baselines: (2, 2, 1))."""
    map_strides: tuple[int, ...] = (2, 2)
    """Strides of the map encoder's 3x3 convs (the first baselines: (1, 2, 2))."""
    device: str = "cpu"
    """Torch device of the policy: "cpu", "cuda", "cuda:N" or "auto" (CUDA when available);
    the envs and the rollout storage stay on the CPU."""
    update_threads: int = 1
    """Torch threads of the PPO update (2 uses both cores of an idle 2-core machine;
    collection always runs on one thread, where more only contend)."""
    aux_clip: Literal["joint", "separate"] = "joint"
    """oracleegomap_aux: clip the gradient of PPO + auxiliary losses as one vector, or each
    part on its own so the auxiliary losses do not shrink the policy's step
    (PPOConfig.aux_clip)."""
    max_steps: int = 250
    """Step limit of an episode."""
    crop_size: int = 15
    """Side of the (egocentric) map crop the oracle agents observe, odd."""
    env_size: int = 17
    """Side of the house in cells."""
    n_train_layouts: int = 20
    """Training layouts (evaluation layouts are never among them)."""
    layout_family: str = "house"
    """Generator of the train / val / test layouts: "house" or the simpler "rooms" (test_family is
    always the held-out "bsp")."""
    checkpoint_every: int = 5
    """PPO updates between checkpoints (a killed run resumes from the last one)."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds (each trains and evaluates its own agent)."""
    eval_splits: tuple[str, ...] = ("test",)
    """Layout splits to evaluate on: train, val, test (unseen layouts), test_family (held-out family)."""
    eval_episodes: int = 50
    """Evaluation episodes per split and seed."""
    eval_deterministic: bool = False
    """Evaluate with the most likely action instead of sampling the policy."""
    render: bool = True
    """Render one test episode per seed to ``seed_S/episode.png``."""
    task_weight: float = 0.2
    """NeuRO only: λ_b, the planner's weight in the mixture policy (0 turns the planner off)."""
    alpha: float = 0.1
    """NeuRO only: miscoverage of the conformal target sets."""
    plan_E: int = 3
    """NeuRO only: side of the egocentric planning grid (planning cells; plan_E · plan_cell ≤
    crop_size)."""
    plan_cell: int = 1
    """NeuRO only: env cells per planning cell (odd); FOUND's success radius is 1 planning cell
    for plan_cell = 1, else the agent's own planning cell."""
    plan_tau: int = 4
    """NeuRO only: planning horizon (moves per path)."""
    plan_every: int = 1
    """NeuRO only: run the planner every k steps of an episode (the network's policy between)."""
    plan_temperature: float = 0.1
    """NeuRO only: smoothing of the planner LP on the PPO gradient path (> 0)."""
    plan_outside: bool = False
    """NeuRO only: true lets nature put a target on the never-detected outside cell (DESIGN
    4.1); false (default) plays the game on the grid's cells (NeuroConfig.outside_in_game)."""
    planner: Literal["auto", "u_mon", "s_mon_star", "s_mon_sharp"] = "auto"
    """NeuRO only: planner variant (auto: S-MON* for smon, U-MON* for umon)."""
    aggregator: Literal["gvm", "weighted"] = "gvm"
    """NeuRO only: combine the env and task PPO surrogates by GVM or a 0.8 / 0.2 weighted sum."""
    act_planner: Literal["game", "smoothed"] = "smoothed"
    """NeuRO only: act with the smoothed LP that PPO differentiates (the PPO ratio is then 1 at
    the start of an update) or the exact one (about a quarter faster, but on U-MON its
    tie-broken vertex plans differ from the smoothed ones: 70-78 % of samples clipped)."""
    ablation: Literal["none", "nominal_planner", "eto"] = "none"
    """NeuRO only: the full agent, the nominal planner (point forecast), or ETO (no task gradient)."""
    task_objective: Literal["potential", "realized"] = "potential"
    """NeuRO only: the second objective beside the env surrogate: the PPO surrogate of the
    potential-based task stream, or the plans' realized search cost at the true target cells
    through the LP (decision-focused; NeuroConfig.task_objective)."""
    plan_gate: Literal["always", "in_grid"] = "always"
    """NeuRO only: every remaining target enters the planner's game, or only those whose
    calibrated set excludes the outside cell (the sets locate them in the planning grid;
    NeuroConfig.plan_gate)."""
    grad_clip: Literal["global", "per_module"] = "global"
    """NeuRO only: clip the update's whole gradient norm at max_grad_norm, or the network's and
    NeuRO's own (PICNN, task value head) each (NeuroConfig.grad_clip)."""

    def __post_init__(self) -> None:
        if self.agent not in AGENTS and self.agent != NEURO_AGENT:
            raise ValueError(
                f"config key 'agent' must be one of {sorted(AGENTS) + [NEURO_AGENT]}, "
                f"got {self.agent!r}"
            )
        if self.task not in ("smon", "umon"):
            raise ValueError(f"config key 'task' must be 'smon' or 'umon', got {self.task!r}")
        if self.m not in (1, 2, 3):
            raise ValueError(f"config key 'm' must be 1, 2 or 3, got {self.m!r}")
        if not isinstance(self.k, int) or not self.m <= self.k <= 8:
            raise ValueError(f"config key 'k' must be an int in [m, 8], got {self.k!r}")
        positive = (
            "total_frames",
            "num_envs",
            "rollout_len",
            "epochs",
            "num_minibatches",
            "hidden",
            "max_steps",
            "n_train_layouts",
            "checkpoint_every",
            "eval_episodes",
            "update_threads",
        )
        for key in positive:
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"config key '{key}' must be a positive int, got {v!r}")
        if self.num_envs % self.num_minibatches:
            raise ValueError(
                f"config key 'num_minibatches' ({self.num_minibatches}) must "
                f"divide num_envs ({self.num_envs})"
            )
        if not (isinstance(self.lr, float | int) and 0 < self.lr < 1):
            raise ValueError(f"config key 'lr' must be in (0, 1), got {self.lr!r}")
        if self.crop_size < 3 or self.crop_size % 2 == 0:
            raise ValueError(f"config key 'crop_size' must be odd and >= 3, got {self.crop_size!r}")
        if not isinstance(self.device, str) or not self.device:
            raise ValueError(f"config key 'device' must be a device string, got {self.device!r}")
        if self.layout_family not in ("house", "rooms"):
            raise ValueError(
                f"config key 'layout_family' must be 'house' or 'rooms', got {self.layout_family!r}"
            )
        if self.env_size < 9:
            raise ValueError(f"config key 'env_size' must be >= 9, got {self.env_size!r}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(
                f"config key 'seeds' must be non-empty and distinct, got {self.seeds!r}"
            )
        try:  # the PPO keys are checked by PPOConfig itself, as the NeuRO keys by self.neuro()
            self.ppo()
        except ValueError as exc:
            raise ValueError(f"config (PPO): {exc}") from exc
        bad = [s for s in self.eval_splits if s not in EVAL_SPLITS]
        if bad or not self.eval_splits:
            raise ValueError(
                f"config key 'eval_splits' must be drawn from {list(EVAL_SPLITS)}, "
                f"got {list(self.eval_splits)}"
            )
        if self.agent == NEURO_AGENT:
            if self.device not in ("cpu", "auto"):
                raise ValueError(
                    f"config key 'device' must be 'cpu' or 'auto' for agent 'neuro' (its "
                    f"planner's LPs are CPU solvers), got {self.device!r}"
                )
            if not (isinstance(self.plan_E, int) and 1 <= self.plan_E <= self.crop_size):
                raise ValueError(
                    f"config key 'plan_E' must be an int in [1, crop_size = {self.crop_size}], "
                    f"got {self.plan_E!r}"
                )
            if not (isinstance(self.plan_cell, int) and self.plan_cell >= 1
                    and self.plan_E * self.plan_cell <= self.crop_size):
                raise ValueError(
                    f"config key 'plan_cell' must be an int >= 1 with plan_E * plan_cell <= "
                    f"crop_size = {self.crop_size}, got {self.plan_cell!r} (plan_E = "
                    f"{self.plan_E})"
                )
            try:
                self.neuro()
            except ValueError as exc:
                raise ValueError(f"config (agent 'neuro'): {exc}") from exc

    def ppo(self) -> PPOConfig:
        return PPOConfig(
            num_envs=self.num_envs,
            rollout_len=self.rollout_len,
            epochs=self.epochs,
            num_minibatches=self.num_minibatches,
            lr=float(self.lr),
            linear_decay=self.lr_decay,
            chunk_updates=self.checkpoint_every,
            update_threads=self.update_threads,
            aux_clip=self.aux_clip,
        )

    def policy(self) -> PolicyConfig:
        return PolicyConfig(
            hidden=self.hidden,
            visual_strides=tuple(self.visual_strides),
            map_strides=tuple(self.map_strides),
        )

    def neuro(self) -> NeuroConfig:
        """NeuRO's settings from the ``NeuRO only`` keys (the rest at NeuroConfig's defaults)."""
        return NeuroConfig(
            task_weight=float(self.task_weight),
            alpha=float(self.alpha),
            E=self.plan_E,
            cell=self.plan_cell,
            success_radius=1 if self.plan_cell == 1 else 0,
            outside_in_game=bool(self.plan_outside),
            tau=self.plan_tau,
            plan_every=self.plan_every,
            temperature=float(self.plan_temperature),
            variant=None if self.planner == "auto" else self.planner,
            aggregator=self.aggregator,
            act_smoothed=self.act_planner == "smoothed",
            ablation=self.ablation,
            task_objective=self.task_objective,
            plan_gate=self.plan_gate,
            grad_clip=self.grad_clip,
        )

    def training_meta(self, seed: int) -> dict[str, Any]:
        """The keys a checkpoint must agree on to be resumed (the NeuRO keys for NeuRO only)."""
        skip = EVAL_ONLY if self.agent == NEURO_AGENT else EVAL_ONLY + NEURO_KEYS
        d = {k: v for k, v in asdict(self).items() if k not in skip}
        if d.get("aux_clip") == "joint":  # the default, from before the key: old runs resume
            del d["aux_clip"]
        d["seed"] = int(seed)
        return d


class NavigationDomain(tbro.Domain):
    """MultiON on minigrid: NoMap / OracleMap / OracleEgoMap (+aux) PPO + GRU baselines and the
    NeuRO agent (``agent="neuro"``)."""

    name: ClassVar[str] = "navigation"
    Config: ClassVar[type] = NavigationConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = {
        # a few minutes on 2 shared cores: a smoke run with every output file, on the small
        # houses and constant lr of benchmarks/nav_baselines.py (16 of its 64 updates)
        "quick": {
            "total_frames": 16_384, "eval_episodes": 50, "seeds": (0,), "env_size": 11,
            "max_steps": 200, "lr": 1e-3, "lr_decay": False,
        },
        # the paper-style run: ~2M frames per seed (hours on this machine), 3 seeds
        "full": {
            "total_frames": 2_000_000,
            "max_steps": 500,
            "seeds": (0, 1, 2),
            "eval_splits": ("test", "test_family"),
            "eval_episodes": 500,
            "checkpoint_every": 20,
        },
    }

    preset_docs: ClassVar[dict[str, str]] = {
        "quick": "a smoke run with every output file: 16k frames, small houses, constant lr",
        "full": "the paper-style run: 2M frames per seed (hours), 3 seeds, two test splits",
    }

    def run(self, run_dir: Path, progress: bool = True) -> dict[str, Any]:
        """Train every seed (resuming), evaluate, write the table; return the per-split metrics."""
        torch.set_num_threads(1)
        cfg: NavigationConfig = self.config
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "config.json", asdict(cfg))
        env_kw = {
            "size": cfg.env_size, "n_train_layouts": cfg.n_train_layouts,
            "layout_family": cfg.layout_family,
        }
        common = dict(
            m=cfg.m, k=cfg.k, max_steps=cfg.max_steps, crop_size=cfg.crop_size, env_kwargs=env_kw
        )
        resolve_device(cfg.device)  # fail fast: "cuda" without a GPU names the key
        make_train = make_env_factory(cfg.agent, cfg.task, split="train", **common)
        factories = {
            s: make_env_factory(cfg.agent, cfg.task, split=s, **common) for s in cfg.eval_splits
        }
        render_split = "test" if "test" in cfg.eval_splits else cfg.eval_splits[0]
        make_render = make_env_factory(
            cfg.agent, cfg.task, split=render_split, render_mode="rgb_array", **common
        )
        ppo = cfg.ppo()
        fpu = ppo.frames_per_update
        n_updates = total_updates_for(cfg.total_frames, ppo)
        bar = tqdm(
            total=len(cfg.seeds) * n_updates * fpu,
            unit="frame",
            unit_scale=True,
            disable=not progress,
            desc=f"navigation {cfg.agent} {cfg.task}",
        )
        per_seed: list[dict[str, dict[str, float]]] = []
        curves: list[dict[str, Any]] = []
        try:
            for seed in cfg.seeds:
                sd = run_dir / f"seed_{seed}"
                summary, rows = self._run_seed(
                    cfg, seed, sd, make_train, factories, make_render, bar, fpu, n_updates
                )
                per_seed.append(summary)
                curves += [{"seed": seed, **r} for r in rows]
        finally:
            bar.close()
        atomic_write_csv(run_dir / "learning_curves.csv", curves)
        agg = aggregate_seeds(per_seed)
        table = []
        for split, row in agg.items():
            table.append(
                {
                    "agent": cfg.agent,
                    "task": cfg.task,
                    "m": cfg.m,
                    "split": split,
                    "frames_per_seed": n_updates * fpu,
                    **row,
                }
            )
        atomic_write_csv(run_dir / "metrics.csv", table)
        result = {
            "agent": cfg.agent,
            "task": cfg.task,
            "m": cfg.m,
            "frames_per_seed": n_updates * fpu,
            "seeds": list(cfg.seeds),
            "splits": agg,
        }
        atomic_write_json(run_dir / "metrics.json", result)
        atomic_write_text(run_dir / "summary.md", _markdown(table))
        return result

    @staticmethod
    def _run_seed(
        cfg: NavigationConfig,
        seed: int,
        sd: Path,
        make_train: Any,
        factories: dict[str, Any],
        make_render: Any,
        bar: Any,
        fpu: int,
        n_updates: int,
    ) -> tuple[dict[str, dict[str, float]], list[dict[str, Any]]]:
        meta = cfg.training_meta(seed)
        eval_path = sd / "eval_metrics.json"
        eval_key = {
            "meta": meta,
            "eval_splits": list(cfg.eval_splits),
            "eval_episodes": cfg.eval_episodes,
            "eval_deterministic": cfg.eval_deterministic,
        }
        state = load_checkpoint(sd / "checkpoint.pt")
        if state is not None:
            bar.update(int(state["trainer"]["update_idx"]) * fpu)
        if eval_path.exists() and state is not None:
            done = json.loads(eval_path.read_text())
            if done.get("key") == eval_key and state["trainer"]["update_idx"] == n_updates:
                return done["metrics"], list(state["trainer"]["rows"])

        def on_update(row: dict[str, float]) -> None:
            bar.update(fpu)
            post = {k: f"{row[f'ep_{k}']:.2f}" for k in ("return", "success") if f"ep_{k}" in row}
            bar.set_postfix(seed=seed, **post)

        policy, rows = train_seed(
            cfg.agent,
            make_train,
            cfg.policy(),
            cfg.ppo(),
            cfg.total_frames,
            seed,
            run_dir=sd,
            meta=meta,
            on_update=on_update,
            device=cfg.device,
            neuro=cfg.neuro() if cfg.agent == NEURO_AGENT else None,
        )
        atomic_torch_save(policy.state_dict(), sd / "policy.pt")
        ep_rows, summary = evaluate_splits(
            policy,
            factories,
            cfg.eval_episodes,
            seed=10_000 + seed,
            num_envs=min(8, cfg.eval_episodes),
            deterministic=cfg.eval_deterministic,
        )
        atomic_write_csv(sd / "eval_episodes.csv", ep_rows)
        if cfg.render:
            save_episode_render(policy, make_render, sd / "episode.png", seed=seed)
        atomic_write_json(eval_path, {"key": eval_key, "metrics": summary})
        return summary, rows


def _markdown(table: list[dict[str, Any]]) -> str:
    """Success / Progress / SPL / PPL as mean ± std over seeds (± std over episodes if 1 seed)."""
    names = {"success": "Success", "progress": "Progress", "spl": "SPL", "ppl": "PPL"}
    head = (
        "| agent | task | m | split | seeds | frames/seed | "
        + " | ".join(names[m] for m in METRICS)
        + " |"
    )
    lines = [head, "|---|---|---|---|---|---|" + "---|" * len(METRICS)]
    for r in table:
        std_kind = "seed_std" if r["seeds"] > 1 else "episode_std"
        cells = [f"{r[f'{m}_mean']:.3f} ± {r[f'{m}_{std_kind}']:.3f}" for m in METRICS]
        lines.append(
            f"| {r['agent']} | {r['task']} | {r['m']} | {r['split']} | "
            f"{int(r['seeds'])} | {r['frames_per_seed']} | " + " | ".join(cells) + " |"
        )
    note = (
        "\n± is the std over seeds (over episodes when there is one seed); metrics.csv has both.\n"
    )
    return "\n".join(lines) + "\n" + note
