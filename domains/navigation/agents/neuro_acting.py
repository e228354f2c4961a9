"""Acting with the NeuRO agent: one step for N envs (network, target slots, planner, mixture),
the evaluation loop and a one-env actor for rendering. Shared by training
(:class:`~tbro_domains.navigation.agents.neuro_trainer.NeuroTrainer`) and evaluation, so both
act with exactly the same policy."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from tbro_domains.navigation.agents.neuro import (
    NeuroPolicy,
    TaskPlan,
    make_planner,
    mixture,
    plan_steps,
    target_slots,
)
from tbro_domains.navigation.agents.policy import obs_to_tensors
from tbro_domains.navigation.agents.ppo import (
    EnvFactory,
    finished_episode_metrics,
    make_vector_env,
)
from tbro_domains.navigation.planner import NominalPlanner, SearchPlanner
from tbro_domains.navigation.planning_grid import blocked_cells


class NeuroActing:
    """One acting step of the NeuRO agent for N envs (shared by training and evaluation)."""

    def __init__(self, policy: NeuroPolicy, planner: SearchPlanner | NominalPlanner,
                 n_slots: int) -> None:
        self.policy, self.planner, self.n_slots = policy, planner, int(n_slots)
        self.nc = policy.neuro

    @torch.no_grad()
    def step(self, obs: dict[str, Tensor], h: Tensor, masks: Tensor, ep_steps: np.ndarray,
             q: float) -> dict[str, Tensor]:
        """Network step, target slots, planning where due; the mixture's probabilities."""
        pol, nc = self.policy, self.nc
        logits, values, h_new = pol.step({k: obs[k] for k in pol.obs_keys}, h, masks)
        pi_net = torch.softmax(logits, -1)
        cats = target_slots(obs["goal"], self.n_slots)
        N = len(h)
        planned = torch.as_tensor(ep_steps % nc.plan_every == 0) & (cats >= 0).any(1)
        if nc.task_weight == 0.0:
            planned = torch.zeros(N, dtype=torch.bool)
        blocked = torch.as_tensor(blocked_cells(obs["map"].numpy(), nc.E, nc.cell),
                                  dtype=torch.float32)
        pi_task = pi_net.clone()
        value = torch.zeros(N)
        ok = torch.zeros(N, dtype=torch.bool)
        informative = torch.zeros(N)
        beliefs = torch.full((N, self.n_slots, pol.n_cells), float("nan"))
        if bool(planned.any()):
            idx = torch.nonzero(planned).squeeze(1)
            tp: TaskPlan = plan_steps(pol, self.planner, h_new[idx], cats[idx], blocked[idx],
                                      pi_net[idx], q)
            pi_task[idx], value[idx], ok[idx] = tp.pi_task, tp.value, tp.ok
            planned[idx] = tp.gated  # with plan_gate="in_grid": only where a target entered
            informative[idx] = tp.informative
            beliefs[idx] = tp.beliefs.float()
        probs = mixture(pi_net, pi_task, nc.task_weight, planned)
        return {"logits": logits, "values": values, "h": h_new, "pi_task": pi_task,
                "probs": probs, "planned": planned, "value": value, "ok": ok, "cats": cats,
                "informative": informative, "beliefs": beliefs,
                "blocked": blocked, "task_values": pol.task_critic(h_new).squeeze(-1)}


def sample_mixture(probs: Tensor, generator: torch.Generator, deterministic: bool) -> Tensor:
    """A categorical sample (or the argmax) of action probabilities, with an explicit
    generator so runs are reproducible."""
    if deterministic:
        return probs.argmax(-1)
    return torch.multinomial(probs, 1, generator=generator).squeeze(-1)


@torch.no_grad()
def evaluate_neuro(policy: NeuroPolicy, make_env: EnvFactory, episodes: int, num_envs: int = 4,
                   seed: int = 0, deterministic: bool = False,
                   variant: str | None = None, q: float | None = None,
                   pairs: list[tuple[Tensor, Tensor]] | None = None) -> list[dict[str, float]]:
    """:func:`~tbro_domains.navigation.agents.ppo.evaluate_policy` for the NeuRO agent: acts with
    the mixture (the planner of ``policy.neuro``, the calibrated ``policy.q``). ``variant``
    swaps the planner (e.g. U-MON* / S-MON* / S-MON# on S-MON) without retraining: the sets
    and ``q`` are the same, only the game changes; ``q`` replaces the calibrated threshold
    (e.g. one recalibrated at another α), the sets and the network being the same.

    Where the envs carry privileged info (NeuRO's envs do), every episode also counts its
    (step, remaining target) pairs: ``pairs``, ``covered`` (the true planning cell is in the
    target's set, ``g(x_i, e_cell) ≤ q``) and ``pred_errors`` (the most likely cell,
    ``argmin_v g(x_i, e_v)``, is not the true one); with ``pairs`` given, the ``(x_i, cell)``
    pairs are appended to it (calibration data for :func:`recalibrated_threshold`)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if q is not None and not (isinstance(q, int | float) and not math.isnan(q)):
        raise ValueError(f"q must be a number (or None for the calibrated policy.q), got {q!r}")
    q_act = float(policy.q) if q is None else float(q)
    num_envs = max(1, min(num_envs, episodes))
    quota = [episodes // num_envs + (1 if i < episodes % num_envs else 0) for i in range(num_envs)]
    envs = make_vector_env(make_env, num_envs)
    gen = torch.Generator().manual_seed(int(seed))
    try:
        env0 = envs.envs[0].unwrapped
        n_slots = int(env0.num_goals) if env0.task == "umon" else 1
        nc = policy.neuro if variant is None else replace(policy.neuro, variant=variant)
        acting = NeuroActing(policy, make_planner(nc, policy.picnn, env0.task, nc.act_smoothed),
                             n_slots)
        obs, infos = envs.reset(seed=[int(seed) * 10_007 + i for i in range(num_envs)])
        o = obs_to_tensors(obs)
        h = policy.initial_state(num_envs)
        masks = torch.zeros(num_envs)
        ret = np.zeros(num_envs)
        steps = np.zeros(num_envs, dtype=np.int64)
        counts = np.zeros((num_envs, 3))  # pairs, covered, prediction errors of the episode
        privileged = isinstance(infos.get("privileged"), dict)
        results: list[list[dict[str, float]]] = [[] for _ in range(num_envs)]
        while any(len(results[i]) < quota[i] for i in range(num_envs)):
            out = acting.step(o, h, masks, steps, q_act)
            h = out["h"]
            if privileged:
                counts += _set_counts(policy, out, infos, q_act, pairs)
            a = sample_mixture(out["probs"], gen, deterministic)
            obs, rew, term, trunc, infos = envs.step(a.numpy())
            ret += np.asarray(rew, dtype=np.float64)
            steps += 1
            done = np.logical_or(term, trunc)
            for i in np.nonzero(done)[0]:
                if len(results[i]) < quota[i]:
                    ep = finished_episode_metrics(infos, int(i))
                    ep.update({"return": float(ret[i]), "env": int(i), "episode": len(results[i])})
                    if privileged:
                        ep.update(zip(("pairs", "covered", "pred_errors"),
                                      counts[i].tolist(), strict=True))
                    results[i].append(ep)
                ret[i] = 0.0
                steps[i] = 0
                counts[i] = 0.0
            o = obs_to_tensors(obs)
            masks = torch.as_tensor(1.0 - done.astype(np.float32))
    finally:
        envs.close()
    return [ep for per_env in results for ep in per_env]


def _set_counts(policy: NeuroPolicy, out: dict[str, Tensor], infos: dict[str, Any], q: float,
                pairs: list[tuple[Tensor, Tensor]] | None) -> np.ndarray:
    """(N, 3) per env: the step's (remaining target) pairs, how many have their true cell in
    the set (score ≤ q) and how many a wrong most likely cell; appends the pairs to ``pairs``."""
    from tbro_domains.navigation.agents.neuro_trainer import true_cells

    nc = policy.neuro
    cats = out["cats"]
    cells = true_cells(infos, cats, nc.E, nc.cell)              # (N, n_slots), −1: none
    have = cells >= 0
    counts = np.zeros((cats.shape[0], 3))
    if not bool(have.any()):
        return counts
    x = policy.target_features(out["h"], cats)[have.reshape(-1)]
    c = cells[have]
    scores = policy.cell_scores(x)                              # (M, V)
    covered = scores.gather(1, c.unsqueeze(1)).squeeze(1) <= q
    wrong = scores.argmin(1) != c
    env = torch.nonzero(have)[:, 0].numpy()
    np.add.at(counts[:, 0], env, 1.0)
    np.add.at(counts[:, 1], env, covered.double().numpy())
    np.add.at(counts[:, 2], env, wrong.double().numpy())
    if pairs is not None:
        pairs.append((x.detach().clone(), c.clone()))
    return counts


def recalibrated_threshold(policy: NeuroPolicy, pairs: list[tuple[Tensor, Tensor]],
                           alpha: float) -> float:
    """The split-conformal ``q`` at level ``alpha`` of the current PICNN's scores on
    ``pairs`` (collected by :func:`evaluate_neuro`, e.g. on the training layouts), as the
    trainer's calibrator computes it (+inf when there are too few pairs)."""
    from tbro_domains.navigation.agents.rollout_calibration import RolloutCalibrator

    if not pairs:
        raise ValueError("pairs is empty: collect calibration pairs with evaluate_neuro first")
    x = torch.cat([p[0] for p in pairs])
    c = torch.cat([p[1] for p in pairs])
    cal = RolloutCalibrator(alpha, policy.x_dim, capacity=max(1, int(c.shape[0])))
    cal.add(x, c)
    return cal.recalibrate(lambda xs, cs: policy.score(xs, cs))


class NeuroActor:
    """Stateful ``obs -> action`` callable of the NeuRO agent for one env (rendering helpers)."""

    def __init__(self, policy: NeuroPolicy, task: str, n_slots: int, seed: int = 0,
                 deterministic: bool = False) -> None:
        self.policy, self.deterministic = policy, deterministic
        self.acting = NeuroActing(policy, make_planner(policy.neuro, policy.picnn, task,
                                                      policy.neuro.act_smoothed),
                                  n_slots)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.h = policy.initial_state(1)
        self.masks = torch.zeros(1)
        self.steps = np.zeros(1, dtype=np.int64)
        #: nature's worst-case location distributions (n_slots, V) of the last decision (NaN
        #: where it did not plan): the belief heatmap
        self.last_beliefs = np.full((n_slots, policy.n_cells), np.nan)

    @torch.no_grad()
    def __call__(self, obs: dict[str, Any]) -> int:
        o = obs_to_tensors({k: np.asarray(obs[k])[None] for k in self.policy.obs_keys})
        out = self.acting.step(o, self.h, self.masks, self.steps, float(self.policy.q))
        self.last_beliefs = out["beliefs"][0].numpy()
        self.h, self.masks = out["h"], torch.ones(1)
        self.steps += 1
        return int(sample_mixture(out["probs"], self.generator, self.deterministic)[0])


def make_neuro_actor(policy: NeuroPolicy, env: gym.Env, seed: int = 0) -> NeuroActor:
    """A :class:`NeuroActor` for ``env`` (reads its task and number of goals)."""
    u = env.unwrapped
    return NeuroActor(policy, u.task, int(u.num_goals) if u.task == "umon" else 1, seed)
