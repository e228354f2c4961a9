"""Recurrent PPO for the NeuRO agent: the mixture policy, two reward streams, GVM, calibration.

:class:`NeuroTrainer` is a :class:`~tbro_domains.navigation.agents.ppo.PPOTrainer` (same chunks,
same exact resume, same log rows) whose collection acts with the mixture
``π = (1 − λ_b) π_net + λ_b π_task`` (:mod:`~tbro_domains.navigation.agents.neuro`; the planner's
smoothed LP by default, or the exact one, backend ``"game"``, with ``act_smoothed=False``; the acting
step is :class:`~tbro_domains.navigation.agents.neuro_acting.NeuroActing`), and whose update

* recomputes ``log π(a)`` of the mixture through the *smoothed* planner (backend ``"qp"``,
  temperature ρ > 0), so the gradient reaches the PICNN (and the GRU) through the LP; the stored
  log-probabilities are the behaviour policy's (the smoothed or the exact LP), so PPO's ratio
  is the importance weight of the smoothed policy against it (``logp_gap`` logs its size at
  the update's start);
* has two PPO surrogates with the same ratio: the environment's advantage (critic ``V``) and the
  task advantage (its own head ``V_task``) of ``r_task = γ Φ(s') − Φ(s)``, ``Φ = −robust value``
  (potential-based, so it cannot change the optimal policy; Φ of a terminal state is 0, Φ is held
  between planning steps and after a failed plan, a step-limit truncation bootstraps with
  ``V_task``); the two surrogate gradients are combined by :class:`tbro.GVM` (or
  :class:`tbro.WeightedSum`, ``NeuroConfig.aggregator``), the value losses, the entropy of
  ``π_net`` and the PICNN's prediction loss are added to that direction;
* logs the size of each surrogate's gradient on the PICNN's parameters (``picnn_env_grad``,
  ``picnn_task_grad``: the norms of ∇L_env and ∇L_task restricted to the PICNN, before they are
  combined), the measure of how much the task reaches the sets (with the weighted sum: the first
  minibatch's; the later ones take one backward pass of the weighted loss, the same gradient);
* then recalibrates ``q`` from the buffer of past rollouts' (x_i, true cell) pairs; the next
  rollout acts with it and logs its empirical coverage on its own (held-out) pairs.

The planner runs on the steps ``t`` of an episode with ``t % plan_every == 0`` (every step by
default) and never when ``λ_b = 0``: then the trainer collects exactly the baseline's actions.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict
from typing import Any

import numpy as np
import torch
from torch import Tensor

from tbro.aggregators import WeightedSum, make_aggregator
from tbro_domains.navigation.agents.neuro import (
    NeuroConfig,
    NeuroPolicy,
    make_planner,
    mixture_log_prob,
    plan_steps,
)
from tbro_domains.navigation.agents.neuro_acting import NeuroActing, sample_mixture
from tbro_domains.navigation.agents.ppo import (
    EnvFactory,
    PPOConfig,
    PPOTrainer,
)
from tbro_domains.navigation.agents.rollout_calibration import RolloutCalibrator
from tbro_domains.navigation.agents.storage import RolloutStorage, compute_gae
from tbro_domains.navigation.planning_grid import goal_cells


class NeuroStorage(RolloutStorage):
    """:class:`RolloutStorage` plus the planning steps, target slots and their true cells, the
    blocked cells, and the task stream (potentials Φ, rewards, values, GAE)."""

    def __init__(self, T: int, N: int, observation_space: Any, obs_keys: tuple[str, ...],
                 hidden: int, n_slots: int, n_cells: int) -> None:
        super().__init__(T, N, observation_space, obs_keys, hidden)
        self.planned = torch.zeros(T, N, dtype=torch.bool)
        self.cats = torch.full((T, N, n_slots), -1, dtype=torch.long)
        self.cells = torch.full((T, N, n_slots), -1, dtype=torch.long)
        self.blocked = torch.zeros(T, N, n_cells)
        self.task_rewards = torch.zeros(T, N)
        self.potentials = torch.zeros(T, N, dtype=torch.float64)
        self.task_values = torch.zeros(T, N)
        self.task_last_value = torch.zeros(N)
        self.task_advantages = torch.zeros(T, N)
        self.task_returns = torch.zeros(T, N)

    def compute_returns(self, gamma: float, lam: float) -> None:
        """GAE(γ, λ) of both streams."""
        super().compute_returns(gamma, lam)
        self.task_advantages, self.task_returns = compute_gae(
            self.task_rewards, self.task_values, self.dones, self.task_last_value, gamma, lam)

    def minibatches(self, num_minibatches: int, generator: torch.Generator | None = None
                    ) -> Iterator[dict[str, Any]]:
        """The base minibatches (same shuffling) with the NeuRO fields of the same envs."""
        for mb in super().minibatches(num_minibatches, generator):
            idx = mb["env_idx"]
            for key in ("planned", "cats", "cells", "blocked", "task_values",
                        "task_advantages", "task_returns"):
                mb[key] = getattr(self, key)[:, idx]
            yield mb


def true_cells(infos: dict[str, Any], cats: Tensor, E: int, cell: int) -> Tensor:
    """(N, n_slots) true planning cell of each slot's goal (−1 for an empty slot) from
    ``infos["privileged"]``: the unfound goal of the slot's category, relative to the pose."""
    priv = infos.get("privileged")
    if not isinstance(priv, dict) or "goal_positions" not in priv:
        raise ValueError("NeuRO needs the env's privileged info (privileged_info=True) for the "
                         "true target cells")
    gp = np.asarray(priv["goal_positions"])            # (N, m, 2)
    gc = np.asarray(priv["goal_categories"])           # (N, m)
    found = np.asarray(priv["found"], dtype=bool)      # (N, m)
    ap = np.asarray(priv["agent_pos"])                 # (N, 2)
    ad = np.asarray(priv["agent_dir"])                 # (N,)
    all_cells = goal_cells(gp, ap[:, None, :], ad[:, None], E, cell)  # (N, m)
    c = cats.numpy()
    match = (gc[:, None, :] == c[:, :, None]) & ~found[:, None, :] & (c[:, :, None] >= 0)
    j = match.argmax(-1)
    out = np.take_along_axis(all_cells, j, 1)
    return torch.as_tensor(np.where(match.any(-1), out, -1))


def clip_gradients(policy: NeuroPolicy, params: list[torch.nn.Parameter], max_norm: float,
                   mode: str) -> tuple[Tensor, Tensor | None]:
    """Clip the gradients of ``params`` in place (``NeuroConfig.grad_clip``): ``"global"`` the
    norm of all of them at ``max_norm``; ``"per_module"`` the baseline network's and NeuRO's
    own (:meth:`NeuroPolicy.neuro_parameters`) each at ``max_norm``. Returns the pre-clip norms
    ``(network or all, NeuRO's own or None)``."""
    if mode == "global":
        return torch.nn.utils.clip_grad_norm_(params, max_norm), None
    if mode != "per_module":
        raise ValueError(f"mode must be 'global' or 'per_module', got {mode!r}")
    own = {id(p) for p in policy.neuro_parameters()}
    net = torch.nn.utils.clip_grad_norm_([p for p in params if id(p) not in own], max_norm)
    sets = torch.nn.utils.clip_grad_norm_([p for p in params if id(p) in own], max_norm)
    return net, sets


class NeuroTrainer(PPOTrainer):
    """Collects with the NeuRO mixture and applies PPO with GVM over the two surrogates."""

    def __init__(self, make_env: EnvFactory, policy: NeuroPolicy, config: PPOConfig, seed: int,
                 total_updates: int) -> None:
        if not isinstance(policy, NeuroPolicy):
            raise TypeError(f"policy must be a NeuroPolicy, got {type(policy).__name__}")
        super().__init__(make_env, policy, config, seed, total_updates)
        env = self.envs.envs[0].unwrapped
        if not getattr(env, "privileged_info", False):
            raise ValueError("make_env must build envs with privileged_info=True (NeuRO's "
                             "prediction loss and calibration need the true target cells)")
        self.task = str(env.task)
        self.n_slots = int(env.num_goals) if self.task == "umon" else 1
        self.nc: NeuroConfig = policy.neuro
        self.storage = NeuroStorage(config.rollout_len, config.num_envs,
                                    self.envs.single_observation_space, policy.obs_keys,
                                    policy.hidden_size, self.n_slots, policy.n_cells)
        act_planner = make_planner(self.nc, policy.picnn, self.task, self.nc.act_smoothed)
        self.acting = NeuroActing(policy, act_planner, self.n_slots)
        self.grad_planner = make_planner(self.nc, policy.picnn, self.task, True)
        self.calibrator = RolloutCalibrator(self.nc.alpha, policy.x_dim, self.nc.calib_capacity)
        self.aggregator = make_aggregator(self.nc.aggregator, self.nc.weights)
        self._rollout_q = self.calibrator.q
        self._collect_stats: dict[str, float] = {}

    # ----------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """The base state plus the calibration buffer and NeuRO's config."""
        out = super().state_dict()
        out["calibrator"] = self.calibrator.state_dict()
        out["neuro_config"] = asdict(self.nc)
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the NeuRO config must match)."""
        if state.get("neuro_config") != asdict(self.nc):
            raise ValueError("checkpoint was written with a different NeuRO config")
        super().load_state_dict(state)
        self.calibrator.load_state_dict(state["calibrator"])
        self.policy.q.fill_(self.calibrator.q)

    # ------------------------------------------------------------ collection
    def _begin_chunk(self, chunk: int) -> None:
        super()._begin_chunk(chunk)
        self._infos = self._reset_infos
        self._phi = np.zeros(self.cfg.num_envs)

    def _true_cells(self, cats: Tensor) -> Tensor:
        return true_cells(self._infos, cats, self.nc.E, self.nc.cell)

    def _potential(self, out: dict[str, Tensor]) -> np.ndarray:
        """Φ = −robust value where a plan was made now, else the held Φ."""
        ok = out["ok"].numpy()
        return np.where(ok, -out["value"].double().numpy(), self._phi)

    @torch.no_grad()
    def collect(self) -> list[dict[str, float]]:
        """One rollout with the mixture policy; fills both reward streams and the slot labels,
        and logs the empirical coverage of the current ``q`` on this rollout's pairs."""
        st, cfg, pol, nc = self.storage, self.cfg, self.policy, self.nc
        N, gamma = cfg.num_envs, cfg.gamma
        q = self.calibrator.q
        self._rollout_q = q
        episodes: list[dict[str, float]] = []
        pairs_x: list[Tensor] = []
        pairs_c: list[Tensor] = []
        scores: list[Tensor] = []
        n_plan = n_fail = 0
        n_informative = 0.0
        st.h0.copy_(self._h)
        for t in range(cfg.rollout_len):
            self._insert_inputs(t)
            out = self.acting.step(self._obs, self._h, self._masks, self._ep_steps, q)
            phi = self._potential(out)
            if t > 0:  # complete r_task of the previous step of continuing episodes
                cont = (1.0 - st.dones[t - 1]).numpy()
                st.task_rewards[t - 1] += torch.as_tensor(gamma * phi * cont, dtype=torch.float32)
            st.task_rewards[t] = torch.as_tensor(-phi, dtype=torch.float32)
            st.potentials[t] = torch.as_tensor(phi)
            self._phi = phi
            cats = out["cats"]
            cells = self._true_cells(cats)
            have = cells >= 0
            if bool(have.any()):
                x = pol.target_features(out["h"], cats)[have.reshape(-1)]
                c = cells[have]
                pairs_x.append(x)
                pairs_c.append(c)
                scores.append(pol.score(x, c))
            planned = out["planned"]
            n_plan += int(planned.sum())
            n_fail += int((planned & ~out["ok"]).sum())
            n_informative += float(out["informative"][planned].sum())
            actions = sample_mixture(out["probs"], self.generator, deterministic=False)
            st.actions[t] = actions
            st.logprobs[t] = mixture_log_prob(out["logits"], out["pi_task"], nc.task_weight,
                                              planned, actions)
            st.values[t] = out["values"]
            st.task_values[t] = out["task_values"]
            st.planned[t], st.cats[t], st.cells[t] = planned, cats, cells
            st.blocked[t] = out["blocked"]
            obs, rewards, done, term, infos, boot = self._step_envs(actions)
            if len(boot):
                fobs = self._final_obs(infos, boot)
                _, v_final, h_final = pol.step(fobs, out["h"][boot], torch.ones(len(boot)))
                rewards[boot] += gamma * v_final
                # the task stream: Φ(final) is the held Φ, plus the bootstrap γ V_task(final)
                vt = pol.task_critic(h_final).squeeze(-1)
                st.task_rewards[t, boot] += torch.as_tensor(
                    gamma * phi[boot], dtype=torch.float32) + gamma * vt
            ended = self._end_step(t, obs, rewards, done, term, infos, out["h"], episodes)
            self._phi[ended] = 0.0
            self._infos = infos
        out = self.acting.step(self._obs, self._h, self._masks, self._ep_steps, q)
        cont = (1.0 - st.dones[-1]).numpy()
        st.task_rewards[-1] += torch.as_tensor(gamma * self._potential(out) * cont,
                                               dtype=torch.float32)
        st.last_value.copy_(out["values"])
        st.task_last_value.copy_(out["task_values"])
        st.compute_returns(cfg.gamma, cfg.gae_lambda)
        s = torch.cat(scores) if scores else torch.zeros(0)
        self._collect_stats = {
            "calib_q": float(q),
            "calib_n": float(len(self.calibrator)),
            "coverage": self.calibrator.coverage(s),
            "planned_frac": n_plan / (cfg.rollout_len * N),
            "plan_failures": float(n_fail),
            "sets_informative": n_informative / max(n_plan, 1),
            "task_reward": float(st.task_rewards.mean()),
        }
        if pairs_x:
            self.calibrator.add(torch.cat(pairs_x), torch.cat(pairs_c))
        return episodes

    # ---------------------------------------------------------------- update
    def update(self) -> dict[str, float]:
        """The PPO update, then the recalibration of ``q`` from the buffer (past rollouts)."""
        stats = super().update()
        stats.update(self._collect_stats)
        pol = self.policy
        q = self.calibrator.recalibrate(lambda x, c: pol.score(x, c))
        pol.q.fill_(q)
        stats["calib_q_next"] = float(q)
        return stats

    def minibatch_losses(self, mb: dict[str, Any], clip: float, stats: dict[str, Tensor]
                         ) -> tuple[Tensor, Tensor, Tensor, dict[str, Tensor]]:
        """``(env surrogate loss, task surrogate loss, shared loss, logs)`` of one minibatch;
        ``stats`` holds the advantage means / stds of both streams."""
        cfg, pol, nc = self.cfg, self.policy, self.nc
        logits, values, feats, _ = pol.forward_seq(mb["obs"], mb["h0"], mb["masks"])
        task_values = pol.task_critic(feats).squeeze(-1)
        T, B = mb["masks"].shape
        pi_net = torch.softmax(logits, -1)
        planned = mb["planned"]
        pi_task = pi_net
        realized = feats.sum() * 0.0  # the realized objective where nothing was planned
        realize = nc.task_objective == "realized"
        if nc.task_weight > 0 and bool(planned.any()):
            flat = torch.nonzero(planned.reshape(-1)).squeeze(1)
            tp = plan_steps(pol, self.grad_planner, feats.reshape(T * B, -1)[flat],
                            mb["cats"].reshape(T * B, -1)[flat],
                            mb["blocked"].reshape(T * B, -1)[flat],
                            pi_net.reshape(T * B, -1)[flat], self._rollout_q,
                            task_gradient=nc.ablation != "eto",
                            cells=mb["cells"].reshape(T * B, -1)[flat] if realize else None)
            pt = pi_net.reshape(T * B, -1).clone()
            pt[flat] = tp.pi_task
            pi_task = pt.view(T, B, -1)
            if tp.realized is not None and bool(tp.ok.any()):
                realized = realized + tp.realized[tp.ok].mean().to(feats.dtype)
        logp = mixture_log_prob(logits, pi_task, nc.task_weight, planned, mb["actions"])
        ratio = torch.exp(logp - mb["logprobs"])
        losses = []
        for key, m, s in (("advantages", stats["adv_mean"], stats["adv_std"]),
                          ("task_advantages", stats["task_adv_mean"], stats["task_adv_std"])):
            adv = mb[key]
            if cfg.normalize_advantage:
                adv = (adv - m) / (s + 1e-8)
            surr = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
            losses.append(-surr.mean())
        if realize:  # the decision-focused task loss replaces the task stream's surrogate
            losses[1] = realized
        value_loss = 0.5 * ((values - mb["returns"]) ** 2).mean()
        task_value_loss = 0.5 * ((task_values - mb["task_returns"]) ** 2).mean()
        logp_all = torch.log_softmax(logits, -1)
        entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
        have = mb["cells"] >= 0
        x = pol.target_features(feats.reshape(T * B, -1), mb["cats"].reshape(T * B, -1))
        pred = pol.prediction_loss(x[have.reshape(-1)], mb["cells"][have])
        shared = (cfg.value_coef * value_loss + nc.task_value_coef * task_value_loss
                  - cfg.entropy_coef * entropy + nc.pred_coef * pred)
        gap = (logp - mb["logprobs"])[planned].abs()
        logs = {
            "policy_loss": losses[0].detach(), "task_policy_loss": losses[1].detach(),
            "value_loss": value_loss.detach(), "task_value_loss": task_value_loss.detach(),
            "entropy": entropy.detach(), "prediction_loss": pred.detach(),
            "approx_kl": (mb["logprobs"] - logp).mean().detach(),
            "clip_frac": ((ratio - 1).abs() > clip).float().mean().detach(),
            "logp_gap": gap.mean().detach() if gap.numel() else torch.zeros(()),
        }
        if realize:
            logs["task_realized"] = realized.detach()
        return losses[0], losses[1], shared, logs

    def _epochs(self, clip: float, adv_mean: float, adv_std: float, sums: dict[str, float]) -> None:
        """The PPO epochs: per minibatch, the aggregated surrogate direction plus the gradient
        of the shared losses, clipped, one Adam step. ``logp_gap`` is the first minibatch's
        (before any step of this update)."""
        cfg, st = self.cfg, self.storage
        stats = {"adv_mean": adv_mean, "adv_std": adv_std,
                 "task_adv_mean": float(st.task_advantages.mean()),
                 "task_adv_std": float(st.task_advantages.std())}
        params = [p for p in self.policy.parameters() if p.requires_grad]
        weighted = isinstance(self.aggregator, WeightedSum)
        first = True
        for _ in range(cfg.epochs):
            for mb in st.minibatches(cfg.num_minibatches, self.generator):
                l_env, l_task, shared, logs = self.minibatch_losses(mb, clip, stats)
                self.optimizer.zero_grad(set_to_none=True)
                if self.nc.task_weight == 0.0:  # no task stream: plain PPO on the env surrogate
                    (l_env + shared).backward()
                    weights = torch.tensor([1.0, 0.0])
                elif weighted and not first:
                    # Σ w_i ∇L_i + ∇shared = ∇(Σ w_i L_i + shared): one backward pass (one
                    # adjoint through the planner) instead of three; the PICNN gradient norms
                    # are the first minibatch's, logged by _aggregate
                    w = self.aggregator.weights
                    (float(w[0]) * l_env + float(w[1]) * l_task + shared).backward()
                    weights = w.float()
                else:
                    self._aggregate(l_env, l_task, shared, params)
                    logs["picnn_env_grad"], logs["picnn_task_grad"] = self.last_picnn_grad
                    weights = self.last_weights
                gn, gs = clip_gradients(self.policy, params, cfg.max_grad_norm,
                                        self.nc.grad_clip)
                if gs is not None:
                    sums["grad_norm_neuro"] = sums.get("grad_norm_neuro", 0.0) + float(gs)
                self.optimizer.step()
                logs["loss"] = (l_env + l_task + shared).detach()
                logs["gvm_env_weight"] = weights[0].detach().float()
                if not first:
                    logs.pop("logp_gap")
                for k, v in logs.items():
                    sums[k] = sums.get(k, 0.0) + float(v)
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(gn)
                first = False
        n = cfg.epochs * cfg.num_minibatches
        # update() divides every sum by n; these are the first minibatch's single values
        for key in ("logp_gap",) + (("picnn_env_grad", "picnn_task_grad") if weighted else ()):
            if key in sums:
                sums[key] *= n

    def _aggregate(self, l_env: Tensor, l_task: Tensor, shared: Tensor,
                   params: list[torch.nn.Parameter]) -> None:
        """``p.grad`` = aggregator(∇L_env, ∇L_task) + ∇shared."""
        rows = []
        for loss in (l_env, l_task):
            gs = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
            rows.append(torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1)
                                   for g, p in zip(gs, params, strict=True)]))
        stacked = torch.stack(rows)
        # the size of each surrogate's gradient on the PICNN (the task's path into the sets)
        ids = {id(p) for p in self.policy.picnn.parameters()}
        sel = torch.cat([torch.full((p.numel(),), id(p) in ids, dtype=torch.bool) for p in params])
        self.last_picnn_grad = stacked[:, sel].norm(dim=1).detach()
        if not bool(stacked[1].any()):
            # an objective without gradient (the realized loss under ETO) is left out: the
            # min-norm point of {g, 0} is 0 and GVM would stop all learning
            w_env = (float(self.aggregator.weights[0])
                     if isinstance(self.aggregator, WeightedSum) else 1.0)
            direction = stacked[0] * w_env
            self.last_weights = torch.tensor([w_env, 0.0])
        else:
            direction = self.aggregator.combine(stacked)
            w = getattr(self.aggregator, "last_weights", None)
            self.last_weights = torch.as_tensor(self.nc.weights) if w is None else w
        gs = torch.autograd.grad(shared, params, allow_unused=True)
        offset = 0
        for p, g in zip(params, gs, strict=True):
            k = p.numel()
            d = direction[offset: offset + k].view_as(p)
            p.grad = (d + g if g is not None else d).clone()
            offset += k
