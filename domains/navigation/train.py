"""Train / evaluate one MultiON agent (a baseline or NeuRO, one seed) with resumable, atomic
outputs.

``NavigationDomain.run`` and ``benchmarks/nav_baselines.py`` both call these functions, so the
numbers in the README come from the same code path as ``tbro run navigation``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from tbro_domains.navigation.agents import (
    NavPolicy,
    PolicyActor,
    PolicyConfig,
    PPOConfig,
    PPOTrainer,
    agent_spec,
    evaluate_policy,
    summarize,
)
from tbro_domains.navigation.agents.neuro import NEURO_ENV_AGENT, NeuroConfig, NeuroPolicy
from tbro_domains.navigation.agents.neuro_acting import evaluate_neuro, make_neuro_actor
from tbro_domains.navigation.agents.neuro_trainer import NeuroTrainer

ENV_ID = "tbro/MultiON-v0"
MAKE_ID = f"tbro_domains.navigation:{ENV_ID}"  # gym.make imports (registers) the domain itself
METRICS: tuple[str, ...] = ("success", "progress", "spl", "ppl")
#: the agent name of NeuRO (not one of the baselines' ``AGENTS``)
NEURO_AGENT = "neuro"


def make_env_factory(
    agent: str,
    task: str,
    m: int,
    k: int,
    split: str,
    max_steps: int,
    crop_size: int,
    env_kwargs: dict[str, Any] | None = None,
    render_mode: str | None = None,
) -> Callable[[], gym.Env]:
    """A zero-argument constructor of ``tbro/MultiON-v0`` for the env-side ``agent`` input.

    The envs carry ``info["privileged"]`` only for agents with auxiliary heads (their labels)
    unless ``env_kwargs`` sets ``privileged_info``: the other baselines never read it. NeuRO
    (``agent="neuro"``) observes what OracleEgoMap does and reads the labels (its true target
    cells)."""
    if agent == NEURO_AGENT:
        env_agent, labels = NEURO_ENV_AGENT, True
    else:
        env_agent, _, labels = agent_spec(agent)
    kwargs = dict(env_kwargs or {})
    kwargs.setdefault("privileged_info", labels)

    def make() -> gym.Env:
        return gym.make(
            MAKE_ID,
            task=task,
            m=m,
            k=k,
            agent=env_agent,
            split=split,
            max_steps=max_steps,
            crop_size=crop_size,
            render_mode=render_mode,
            **kwargs,
        )

    make()  # fail fast (bad env arguments) before any vector env or thread exists
    return make


def resolve_device(device: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else the CPU; any other torch device string as is
    (``"cuda"`` without a GPU raises, naming the argument)."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'auto', got {device!r}") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but torch sees no CUDA GPU")
    return dev


def build_policy(
    agent: str, make_env: Callable[[], gym.Env], policy_cfg: PolicyConfig, seed: int,
    device: str = "cpu", neuro: NeuroConfig | None = None,
) -> NavPolicy:
    """A freshly initialised policy on ``device`` (a :class:`NeuroPolicy` with ``neuro``'s
    settings for ``agent="neuro"``: always on the CPU, where its planner's LPs are solved); the init
    depends only on ``seed`` (it is drawn on the CPU, then moved)."""
    env = make_env()
    try:
        torch.manual_seed(int(seed))
        if agent == NEURO_AGENT:
            if device != "auto" and resolve_device(device).type != "cpu":
                raise ValueError(f"agent 'neuro' runs on the CPU (the planner's LPs are CPU "
                                 f"solvers), got device {device!r}")
            return NeuroPolicy(env.observation_space, int(env.action_space.n), policy_cfg, neuro)
        policy = NavPolicy(env.observation_space, int(env.action_space.n), agent, policy_cfg)
        return policy.to(resolve_device(device))
    finally:
        env.close()


def total_updates_for(total_frames: int, ppo: PPOConfig) -> int:
    """PPO updates needed for ``total_frames`` (rounded up to whole rollouts)."""
    return max(1, math.ceil(total_frames / ppo.frames_per_update))


def load_checkpoint(path: Path) -> dict[str, Any] | None:
    """The checkpoint at ``path`` or None when there is none yet."""
    if not path.exists():
        return None
    from tbro.io import load_checkpoint as load

    return load(path)


def train_seed(
    agent: str,
    make_env: Callable[[], gym.Env],
    policy_cfg: PolicyConfig,
    ppo: PPOConfig,
    total_frames: int,
    seed: int,
    run_dir: Path | None = None,
    meta: dict[str, Any] | None = None,
    on_update: Callable[[dict[str, float]], None] | None = None,
    device: str = "cpu",
    neuro: NeuroConfig | None = None,
) -> tuple[NavPolicy, list[dict[str, float]]]:
    """Train one agent; with ``run_dir``, checkpoint atomically at every chunk boundary and
    resume from ``run_dir/checkpoint.pt`` (identical result to an uninterrupted run).

    ``meta`` (e.g. the run config) is stored in the checkpoint; a resume with different ``meta``
    raises, naming the differing keys, instead of silently mixing two experiments.
    ``agent="neuro"`` trains with :class:`NeuroTrainer` (settings ``neuro``).
    """
    from tbro.io import atomic_torch_save, atomic_write_csv

    policy = build_policy(agent, make_env, policy_cfg, seed, device, neuro)
    n_updates = total_updates_for(total_frames, ppo)
    trainer_cls = NeuroTrainer if agent == NEURO_AGENT else PPOTrainer
    trainer = trainer_cls(make_env, policy, ppo, seed=seed, total_updates=n_updates)
    meta = dict(meta or {})
    ckpt_path = run_dir / "checkpoint.pt" if run_dir is not None else None
    state = load_checkpoint(ckpt_path) if ckpt_path is not None else None
    if state is not None:
        old = state.get("meta", {})
        diff = sorted(k for k in set(old) | set(meta) if old.get(k) != meta.get(k))
        if diff:
            raise ValueError(
                f"{ckpt_path} was written with a different config (keys: {', '.join(diff)}); "
                "use a new run directory"
            )
        trainer.load_state_dict(state["trainer"])

    def save(tr: PPOTrainer) -> None:
        assert run_dir is not None and ckpt_path is not None
        atomic_write_csv(run_dir / "learning_curve.csv", tr.rows)
        atomic_torch_save({"trainer": tr.state_dict(), "meta": meta}, ckpt_path)

    try:
        trainer.train(on_update=on_update, on_checkpoint=save if run_dir is not None else None)
    finally:
        trainer.close()
    return policy, trainer.rows


def evaluate_splits(
    policy: NavPolicy,
    factories: dict[str, Callable[[], gym.Env]],
    episodes: int,
    seed: int,
    num_envs: int = 8,
    deterministic: bool = False,
) -> tuple[list[dict[str, Any]], dict[str, dict[str, float]]]:
    """Evaluate on each split: per-episode rows (with a ``split`` column) and per-split
    mean / std of Success, Progress, SPL, PPL and the return (a :class:`NeuroPolicy` acts with
    its planner mixture)."""
    rows: list[dict[str, Any]] = []
    summary: dict[str, dict[str, float]] = {}
    evaluate = evaluate_neuro if isinstance(policy, NeuroPolicy) else evaluate_policy
    for split, make in factories.items():
        eps = evaluate(
            policy, make, episodes, num_envs, seed=seed, deterministic=deterministic
        )
        summary[split] = summarize(eps, METRICS + ("return",))
        summary[split]["episodes"] = float(len(eps))
        rows += [{"split": split, **ep} for ep in eps]
    return rows, summary


def aggregate_seeds(per_seed: Sequence[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Across seeds: mean of the per-seed means and the std of those means (``*_seed_std``),
    plus the mean within-seed episode std (``*_episode_std``)."""
    out: dict[str, dict[str, float]] = {}
    if not per_seed:
        return out
    for split in per_seed[0]:
        row: dict[str, float] = {"seeds": float(len(per_seed))}
        for k in METRICS + ("return",):
            means = np.array([s[split][f"{k}_mean"] for s in per_seed])
            stds = np.array([s[split][f"{k}_std"] for s in per_seed])
            row[f"{k}_mean"] = float(means.mean())
            row[f"{k}_seed_std"] = float(means.std())
            row[f"{k}_episode_std"] = float(stds.mean())
        out[split] = row
    return out


def save_episode_render(
    policy: NavPolicy, make_render_env: Callable[[], gym.Env], path: Path, seed: int
) -> Path:
    """Write a PNG strip of one evaluation episode (egocentric RGB, depth, top-down view; for
    NeuRO with the planner's belief heatmap under each frame)."""
    from tbro_domains.navigation.env.visualize import save_episode_strip

    env = make_render_env()
    try:
        if isinstance(policy, NeuroPolicy):  # + the planner's belief heatmap under each frame
            from tbro_domains.navigation.agents.neuro_render import save_neuro_episode_strip

            actor = make_neuro_actor(policy, env, seed)
            return save_neuro_episode_strip(env, actor, path, seed=seed, max_frames=24, every=2)
        return save_episode_strip(
            env, path, policy=PolicyActor(policy, seed=seed), seed=seed, max_frames=24, every=2
        )
    finally:
        env.close()
