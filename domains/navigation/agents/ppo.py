"""PPO with a GRU core on vectorised MultiON environments (the settings used: ``PPOConfig``).

Reproducibility and resume: training is cut into *chunks* of ``chunk_updates`` PPO updates. Each
chunk starts from a fixed state derived only from ``(seed, chunk index)``: the envs are reset with
per-chunk seeds, the GRU state is zeroed, and the sampling generator is reseeded (episodes still
running at a chunk boundary are truncated, after being bootstrapped with V(s_T) in the last
rollout, which is the standard truncation treatment). A checkpoint written at a chunk boundary
therefore holds everything the future depends on (network, optimizer, counters, logged rows), so
resuming from it gives exactly the same parameters as an uninterrupted run.

The episodes cut that way (and those still running when training ends) are not hidden: the log
row of a chunk's last update counts them in ``episodes_cut`` and reports their metrics so far as
``cut_*`` (``cut_return``, ``cut_progress``, ``cut_steps``, ...), next to the ``ep_*`` means of
the episodes that ended by themselves (terminated or at the env's step limit).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from tbro_domains.navigation.agents.policy import NavPolicy, obs_to_tensors
from tbro_domains.navigation.agents.storage import RolloutStorage

EnvFactory = Callable[[], gym.Env]


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters; the defaults are the ones used (``NavigationConfig`` and the
    benchmarks override only num_envs, rollout_len, epochs, num_minibatches, lr, linear_decay and
    chunk_updates, and say so).

    Used: 16 envs x T 64 steps, 2 epochs x 4 minibatches of whole sequences (MultiON's epochs
    and minibatches), clip 0.2, gamma 0.99, GAE lambda 0.95, entropy 0.01, value coefficient
    0.5, Adam lr 2.5e-4 (eps 1e-5), max grad norm 0.5, normalised advantages, unclipped value
    loss (``value_clip=None``), aux coefficients 0.25 each (Marza et al.), chunks of 10 updates.
    ``linear_decay`` decays the lr and the policy clip linearly to 0 (the clip floored at
    1e-3); the value clip never decays. ``aux_clip`` (agents with auxiliary heads only):
    ``"joint"`` clips the gradient of PPO + auxiliary losses as one vector (the default, what
    every table used), ``"separate"`` clips the PPO part and the auxiliary part at
    ``max_grad_norm`` each and adds them, so the auxiliary losses no longer shrink the policy
    gradient's step (``benchmarks/nav_clip_scale.py`` measures how much they did).
    ``update_threads`` is torch's thread count during the update only (collection keeps the
    caller's, one thread in the trainers).

    The first baselines used 8 envs x 128 steps and 4 epochs x 2 minibatches: the same 1,024
    frames and 8 gradient steps per update, but twice the forward/backward passes per frame
    and half the batch per policy step while collecting (``benchmarks/nav_ppo_speed.py``
    measures both, and Success against frames for both, side by side).

    MultiON's ``ppo_multinav.yaml`` differs in: 18 envs x 128 steps, max grad norm 0.2, no
    advantage normalisation, and a value loss clipped at the (decaying) policy clip, which on
    unnormalised returns (10-45 in this env at the former reward scale 1.0) freezes the critic
    as the clip shrinks.
    """

    num_envs: int = 16
    rollout_len: int = 64
    epochs: int = 2
    num_minibatches: int = 4
    clip: float = 0.2
    gamma: float = 0.99
    gae_lambda: float = 0.95
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    lr: float = 2.5e-4
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.5
    value_clip: float | None = None
    normalize_advantage: bool = True
    linear_decay: bool = True
    aux_seen_coef: float = 0.25
    aux_direction_coef: float = 0.25
    aux_distance_coef: float = 0.25
    chunk_updates: int = 10
    update_threads: int = 1
    aux_clip: str = "joint"

    def __post_init__(self) -> None:
        positive_ints = (
            "num_envs", "rollout_len", "epochs", "num_minibatches", "chunk_updates",
            "update_threads",
        )
        for key in positive_ints:
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"PPOConfig.{key} must be a positive int, got {v!r}")
        if self.num_envs % self.num_minibatches != 0:
            raise ValueError(
                f"PPOConfig.num_minibatches ({self.num_minibatches}) must divide "
                f"num_envs ({self.num_envs})"
            )
        for key in ("gamma", "gae_lambda"):
            v = getattr(self, key)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"PPOConfig.{key} must be in [0, 1], got {v!r}")
        for key in ("clip", "lr", "adam_eps", "max_grad_norm"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PPOConfig.{key} must be finite and > 0, got {v!r}")
        if self.aux_clip not in ("joint", "separate"):
            raise ValueError(
                f"PPOConfig.aux_clip must be 'joint' or 'separate', got {self.aux_clip!r}")
        vc = self.value_clip
        if vc is not None and (isinstance(vc, bool) or not (np.isfinite(vc) and vc > 0)):
            raise ValueError(f"PPOConfig.value_clip must be None or finite and > 0, got {vc!r}")
        for key in (
            "entropy_coef",
            "value_coef",
            "aux_seen_coef",
            "aux_direction_coef",
            "aux_distance_coef",
        ):
            v = getattr(self, key)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"PPOConfig.{key} must be finite and >= 0, got {v!r}")

    @property
    def frames_per_update(self) -> int:
        return self.num_envs * self.rollout_len


def make_vector_env(make_env: EnvFactory, num_envs: int) -> gym.vector.SyncVectorEnv:
    """Synchronous vector env in SAME_STEP autoreset mode: a finished env is reset inside the
    same ``step`` call, its last observation/info moving to ``final_obs`` / ``final_info``.

    ``copy=False``: the returned observations are the vector env's own buffers, overwritten by
    the next ``step`` (the trainers copy them into the rollout storage or consume them first).
    Subprocess envs (``AsyncVectorEnv``) were measured 3-6x slower here: one step of this env
    is ~0.2 ms, less than the inter-process round trip."""
    return gym.vector.SyncVectorEnv(
        [make_env for _ in range(num_envs)],
        copy=False,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )


def privileged_labels(infos: dict[str, Any], n: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Auxiliary labels for the *current* observations from ``infos["privileged"]``.

    Returns ``(valid, seen, direction, distance_bin)``; envs whose info lacks the labels are
    marked invalid and excluded from the auxiliary losses.
    """
    valid = torch.zeros(n, dtype=torch.bool)
    seen = torch.zeros(n, dtype=torch.long)
    direction = torch.zeros(n, dtype=torch.long)
    dist = torch.zeros(n, dtype=torch.long)
    priv = infos.get("privileged")
    if not isinstance(priv, dict) or "seen" not in priv:
        return valid, seen, direction, dist
    present = np.asarray(priv.get("_seen", np.ones(n, dtype=bool)), dtype=bool)
    for key in ("direction", "distance_bin"):
        if key not in priv:
            return valid, seen, direction, dist
        present &= np.asarray(priv.get("_" + key, np.ones(n, dtype=bool)), dtype=bool)
    valid = torch.as_tensor(present)
    seen = torch.as_tensor(np.asarray(priv["seen"]).astype(np.int64)).clamp(0, 1)
    direction = torch.as_tensor(np.asarray(priv["direction"]).astype(np.int64))
    dist = torch.as_tensor(np.asarray(priv["distance_bin"]).astype(np.int64))
    return valid, seen, direction, dist


def finished_episode_metrics(infos: dict[str, Any], i: int) -> dict[str, float]:
    """``episode_metrics`` of env i's episode that ended at this step ({} if absent)."""
    fin = infos.get("final_info")
    if not isinstance(fin, dict):
        return {}
    em = fin.get("episode_metrics")
    mask = fin.get("_episode_metrics")
    if not isinstance(em, dict) or mask is None or not bool(mask[i]):
        return {}
    out: dict[str, float] = {}
    for k, v in em.items():
        if k.startswith("_"):
            continue
        if em.get("_" + k) is not None and not bool(em["_" + k][i]):
            continue
        out[k] = float(np.asarray(v[i]))
    return out


def sample_actions(logits: Tensor, generator: torch.Generator, deterministic: bool) -> Tensor:
    """Categorical sample (or argmax) with an explicit generator, so runs are reproducible; the
    actions are returned on the CPU, for the envs."""
    if deterministic:
        return logits.argmax(dim=-1).cpu()
    probs = torch.softmax(logits, dim=-1).cpu()  # the generator is a CPU one (any device)
    return torch.multinomial(probs, 1, generator=generator).squeeze(-1)


def _to_device(mb: dict[str, Any], device: torch.device) -> dict[str, Any]:
    """A minibatch (nested dict of tensors) on ``device``; a no-op on the CPU."""
    if device.type == "cpu":
        return mb
    return {k: _to_device(v, device) if isinstance(v, dict) else v.to(device)
            for k, v in mb.items()}


def chunk_seed(seed: int, chunk: int) -> int:
    """Deterministic 31-bit seed for a (run seed, chunk index) pair."""
    return int(np.random.SeedSequence([int(seed), int(chunk)]).generate_state(1)[0] & 0x7FFFFFFF)


class PPOTrainer:
    """Collects rollouts from ``num_envs`` copies of ``make_env`` and applies recurrent PPO."""

    def __init__(
        self,
        make_env: EnvFactory,
        policy: NavPolicy,
        config: PPOConfig,
        seed: int,
        total_updates: int,
    ) -> None:
        if total_updates < 1:
            raise ValueError(f"total_updates must be >= 1, got {total_updates}")
        self.cfg, self.policy, self.seed, self.total_updates = (
            config,
            policy,
            int(seed),
            total_updates,
        )
        self.envs = make_vector_env(make_env, config.num_envs)
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr, eps=config.adam_eps)
        self.storage = RolloutStorage(
            config.rollout_len,
            config.num_envs,
            self.envs.single_observation_space,
            policy.obs_keys,
            policy.hidden_size,
        )
        self.generator = torch.Generator()
        self.update_idx = 0
        self.rows: list[dict[str, float]] = []
        self._chunk_started: int | None = None

    # ----------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """Everything a resume needs (valid at a chunk boundary)."""
        return {
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "update_idx": self.update_idx,
            "rows": list(self.rows),
            "seed": self.seed,
            "ppo_config": asdict(self.cfg),
            "total_updates": self.total_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["seed"] != self.seed or state["ppo_config"] != asdict(self.cfg):
            raise ValueError("checkpoint was written with a different seed or PPO config")
        if state["update_idx"] % self.cfg.chunk_updates != 0 and (
            state["update_idx"] != state["total_updates"]
        ):
            raise ValueError("checkpoint is not at a chunk boundary")
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.update_idx = int(state["update_idx"])
        self.rows = list(state["rows"])
        self._chunk_started = None

    # ------------------------------------------------------------ collection
    def _begin_chunk(self, chunk: int) -> None:
        """Reset envs, memory and the sampling generator from (seed, chunk) only."""
        s = chunk_seed(self.seed, chunk)
        self.generator.manual_seed(s)
        N = self.cfg.num_envs
        obs, infos = self.envs.reset(seed=[s + i for i in range(N)])
        self._reset_infos = infos  # for subclasses that read more labels (NeuroTrainer)
        self._obs = obs_to_tensors(obs)
        self._labels = privileged_labels(infos, N)
        self._h = self.policy.initial_state(N)
        self._masks = torch.zeros(N)
        self._ep_return = np.zeros(N)
        self._ep_steps = np.zeros(N, dtype=np.int64)
        self._chunk_started = chunk

    def _progress(self) -> float:
        return self.update_idx / self.total_updates if self.cfg.linear_decay else 0.0

    def _insert_inputs(self, t: int) -> None:
        """Store step ``t``'s observation, masks and privileged labels (the auxiliary targets)."""
        st = self.storage
        st.insert_obs(t, self._obs, self._masks)
        valid, seen, direction, dist = self._labels
        st.aux_valid[t], st.aux_seen[t] = valid, seen
        st.aux_direction[t], st.aux_distance[t] = direction, dist

    def _step_envs(self, actions: Tensor) -> tuple[Any, Tensor, np.ndarray, np.ndarray,
                                                   dict[str, Any], np.ndarray]:
        """Step every env and count the step into the running episodes: (obs, rewards, done,
        terminated, infos, boot), ``boot`` the envs cut by the step limit (to bootstrap)."""
        obs, rew, term, trunc, infos = self.envs.step(actions.numpy())
        rewards = torch.as_tensor(np.asarray(rew, dtype=np.float32))
        done = np.logical_or(term, trunc)
        self._ep_return += np.asarray(rew, dtype=np.float64)
        self._ep_steps += 1
        boot = np.nonzero(np.logical_and(trunc, np.logical_not(term)))[0]
        return obs, rewards, done, term, infos, boot

    def _final_obs(self, infos: dict[str, Any], boot: np.ndarray) -> dict[str, Tensor]:
        """The true final observations of the envs ``boot`` (the vector env has reset them)."""
        return obs_to_tensors({k: np.stack([infos["final_obs"][i][k] for i in boot])
                               for k in self.policy.obs_keys})

    def _end_step(self, t: int, obs: Any, rewards: Tensor, done: np.ndarray, term: np.ndarray,
                  infos: dict[str, Any], h: Tensor, episodes: list[dict[str, float]]) -> np.ndarray:
        """Store step ``t``'s rewards and dones, log the episodes that ended (returned, as env
        indices) and carry the next observation, labels, hidden state and masks."""
        st = self.storage
        st.rewards[t] = rewards
        st.dones[t] = torch.as_tensor(done, dtype=torch.float32)
        ended = np.nonzero(done)[0]
        for i in ended:
            ep = finished_episode_metrics(infos, int(i))
            ep["return"] = float(self._ep_return[i])
            ep["terminated"] = float(term[i])
            episodes.append(ep)
            self._ep_return[i] = 0.0
            self._ep_steps[i] = 0
        self._obs = obs_to_tensors(obs)
        self._labels = privileged_labels(infos, len(done))
        self._h = h
        self._masks = torch.as_tensor(1.0 - done.astype(np.float32))
        return ended

    @torch.no_grad()
    def collect(self) -> list[dict[str, float]]:
        """Fill the storage with one rollout; return the metrics of episodes that ended in it."""
        st, cfg, pol = self.storage, self.cfg, self.policy
        episodes: list[dict[str, float]] = []
        st.h0.copy_(self._h)
        for t in range(cfg.rollout_len):
            self._insert_inputs(t)
            logits, values, h_new = pol.step(
                {k: self._obs[k] for k in pol.obs_keys}, self._h, self._masks
            )
            actions = sample_actions(logits, self.generator, deterministic=False)
            st.actions[t] = actions
            logp = torch.log_softmax(logits, -1).gather(-1, actions[:, None].to(logits.device))
            st.logprobs[t] = logp[:, 0].cpu()
            st.values[t] = values.cpu()
            obs, rewards, done, term, infos, boot = self._step_envs(actions)
            if len(boot):
                # bootstrap a step-limit truncation with the value of the true final observation
                _, v_final, _ = pol.step(self._final_obs(infos, boot), h_new[boot],
                                         torch.ones(len(boot)))
                rewards[boot] += cfg.gamma * v_final.cpu()
            self._end_step(t, obs, rewards, done, term, infos, h_new, episodes)
        _, last_v, _ = pol.step({k: self._obs[k] for k in pol.obs_keys}, self._h, self._masks)
        st.last_value.copy_(last_v)
        st.compute_returns(cfg.gamma, cfg.gae_lambda)
        return episodes

    def running_episodes(self) -> list[dict[str, float]]:
        """Metrics so far of the episodes in progress (at least one step taken): the episodes a
        chunk reset (or the end of training) cuts. Env metrics come from the unwrapped env's
        ``current_episode_metrics()`` where it has one; ``return`` and ``steps`` always."""
        out: list[dict[str, float]] = []
        for i, env in enumerate(self.envs.envs):
            if self._ep_steps[i] == 0:
                continue
            so_far = getattr(env.unwrapped, "current_episode_metrics", None)
            ep = {k: float(v) for k, v in so_far().items()} if so_far is not None else {}
            ep["return"] = float(self._ep_return[i])
            ep["steps"] = float(self._ep_steps[i])
            out.append(ep)
        return out

    # ---------------------------------------------------------------- update
    def losses(
        self, mb: dict[str, Any], clip: float, adv_mean: float, adv_std: float
    ) -> dict[str, Tensor]:
        """PPO (clipped surrogate, value, entropy) and auxiliary losses on one minibatch.

        ``clip`` (the current, possibly decayed policy clip) only clips the probability ratio; the
        value loss is plain MSE, or clipped at the fixed ``cfg.value_clip`` (in return units)."""
        cfg, pol = self.cfg, self.policy
        mb = _to_device(mb, pol.device)
        logits, values, feats, _ = pol.forward_seq(mb["obs"], mb["h0"], mb["masks"])
        logp_all = torch.log_softmax(logits, -1)
        logp = logp_all.gather(-1, mb["actions"][..., None])[..., 0]
        entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
        adv = mb["advantages"]
        if cfg.normalize_advantage:
            adv = (adv - adv_mean) / (adv_std + 1e-8)
        ratio = torch.exp(logp - mb["logprobs"])
        surr = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
        policy_loss = -surr.mean()
        ret = mb["returns"]
        if cfg.value_clip is not None:
            dv = (values - mb["values"]).clamp(-cfg.value_clip, cfg.value_clip)
            v_clip = mb["values"] + dv
            value_loss = 0.5 * torch.max((values - ret) ** 2, (v_clip - ret) ** 2).mean()
        else:
            value_loss = 0.5 * ((values - ret) ** 2).mean()
        total = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
        out = {
            "policy_loss": policy_loss,
            "value_loss": value_loss,
            "entropy": entropy,
            "approx_kl": (mb["logprobs"] - logp).mean(),
            "clip_frac": ((ratio - 1).abs() > clip).float().mean(),
        }
        aux = self.aux_losses(pol.aux_logits(feats), mb)
        for k, v in aux.items():
            out[k] = v
        if aux:
            out["ppo_loss"] = total
            out["aux_loss"] = (
                cfg.aux_seen_coef * aux.get("aux_seen", 0.0)
                + cfg.aux_direction_coef * aux.get("aux_direction", 0.0)
                + cfg.aux_distance_coef * aux.get("aux_distance", 0.0)
            )
            total = total + out["aux_loss"]
        out["loss"] = total
        return out

    @staticmethod
    def aux_losses(aux_logits: dict[str, Tensor], mb: dict[str, Any]) -> dict[str, Tensor]:
        """Marza et al.'s losses: seen CE on labelled steps; direction / distance CE only where the
        current target has been seen (distance bins beyond the head are clamped to the last)."""
        if not aux_logits:
            return {}
        valid = mb["aux_valid"]
        seen_mask = valid & (mb["aux_seen"] == 1)
        zero = aux_logits["seen"].sum() * 0.0

        def ce(logits: Tensor, labels: Tensor, mask: Tensor) -> Tensor:
            if not bool(mask.any()):
                return zero
            return F.cross_entropy(logits[mask], labels[mask])

        n_dist = aux_logits["distance"].shape[-1]
        return {
            "aux_seen": ce(aux_logits["seen"], mb["aux_seen"], valid),
            "aux_direction": ce(
                aux_logits["direction"],
                mb["aux_direction"].clamp(0, aux_logits["direction"].shape[-1] - 1),
                seen_mask,
            ),
            "aux_distance": ce(
                aux_logits["distance"], mb["aux_distance"].clamp(0, n_dist - 1), seen_mask
            ),
        }

    def update(self) -> dict[str, float]:
        """``epochs`` passes of sequence minibatches over the stored rollout."""
        cfg = self.cfg
        frac = 1.0 - self._progress()
        for g in self.optimizer.param_groups:
            g["lr"] = cfg.lr * frac
        clip = cfg.clip * frac if cfg.linear_decay else cfg.clip
        clip = max(clip, 1e-3)
        adv = self.storage.advantages
        adv_mean, adv_std = float(adv.mean()), float(adv.std())
        sums: dict[str, float] = {}
        threads = torch.get_num_threads()
        torch.set_num_threads(cfg.update_threads)
        try:
            self._epochs(clip, adv_mean, adv_std, sums)
        finally:
            torch.set_num_threads(threads)
        n = cfg.epochs * cfg.num_minibatches
        stats = {k: v / n for k, v in sums.items()}
        stats["lr"] = cfg.lr * frac
        return stats

    def _epochs(self, clip: float, adv_mean: float, adv_std: float, sums: dict[str, float]) -> None:
        """The PPO epochs of one update; adds each minibatch's losses into ``sums``."""
        cfg = self.cfg
        for _ in range(cfg.epochs):
            for mb in self.storage.minibatches(cfg.num_minibatches, self.generator):
                out = self.losses(mb, clip, adv_mean, adv_std)
                self.optimizer.zero_grad(set_to_none=True)
                if cfg.aux_clip == "separate" and "aux_loss" in out:
                    gn, gn_aux = self._separately_clipped(out["ppo_loss"], out["aux_loss"])
                    sums["grad_norm_aux"] = sums.get("grad_norm_aux", 0.0) + float(gn_aux)
                else:
                    out["loss"].backward()
                    gn = torch.nn.utils.clip_grad_norm_(self.policy.parameters(),
                                                        cfg.max_grad_norm)
                self.optimizer.step()
                for k, v in out.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(gn)

    def _separately_clipped(self, ppo_loss: Tensor, aux_loss: Tensor) -> tuple[Tensor, Tensor]:
        """Leave in ``.grad`` the PPO loss's gradient clipped at ``max_grad_norm`` plus the
        auxiliary loss's, clipped on its own; returns both pre-clip norms."""
        params = [p for p in self.policy.parameters() if p.requires_grad]
        max_norm = self.cfg.max_grad_norm
        ppo_loss.backward(retain_graph=True)
        gn = torch.nn.utils.clip_grad_norm_(params, max_norm)
        ppo_grads = [p.grad for p in params]  # kept aside: the next backward makes new tensors
        for p in params:
            p.grad = None
        aux_loss.backward()
        gn_aux = torch.nn.utils.clip_grad_norm_(params, max_norm)
        for p, g in zip(params, ppo_grads, strict=True):
            if g is not None:
                p.grad = g if p.grad is None else p.grad + g
        return gn, gn_aux

    # ----------------------------------------------------------------- train
    def train_update(self) -> dict[str, float]:
        """One collect + update (a new chunk starts at a boundary); returns the log row, with the
        episodes cut at the end of the chunk (``episodes_cut``, ``cut_*``) on its last update."""
        chunk = self.update_idx // self.cfg.chunk_updates
        if self._chunk_started != chunk:
            self._begin_chunk(chunk)
        t0 = time.perf_counter()
        episodes = self.collect()
        stats = self.update()
        dt = time.perf_counter() - t0
        self.update_idx += 1
        row: dict[str, float] = {
            "update": self.update_idx,
            "frames": self.update_idx * self.cfg.frames_per_update,
            "episodes": len(episodes),
        }
        keys = sorted({k for ep in episodes for k in ep})
        for k in keys:
            vals = [ep[k] for ep in episodes if k in ep]
            row[f"ep_{k}"] = float(np.mean(vals)) if vals else float("nan")
        cut = self.running_episodes() if self.at_checkpoint() else []
        row["episodes_cut"] = len(cut)
        for k in sorted({k for ep in cut for k in ep}):
            row[f"cut_{k}"] = float(np.mean([ep[k] for ep in cut if k in ep]))
        row.update(stats)
        row["fps"] = self.cfg.frames_per_update / dt
        self.rows.append(row)
        return row

    def at_checkpoint(self) -> bool:
        """True right after the last update of a chunk (or of training)."""
        return (
            self.update_idx % self.cfg.chunk_updates == 0 or self.update_idx == self.total_updates
        )

    def train(
        self,
        on_update: Callable[[dict[str, float]], None] | None = None,
        on_checkpoint: Callable[[PPOTrainer], None] | None = None,
    ) -> list[dict[str, float]]:
        """Run until ``total_updates``; ``on_checkpoint`` is called at every chunk boundary."""
        while self.update_idx < self.total_updates:
            row = self.train_update()
            if on_update is not None:
                on_update(row)
            if on_checkpoint is not None and self.at_checkpoint():
                on_checkpoint(self)
        return self.rows

    def close(self) -> None:
        self.envs.close()


@torch.no_grad()
def evaluate_policy(
    policy: NavPolicy,
    make_env: EnvFactory,
    episodes: int,
    num_envs: int = 4,
    seed: int = 0,
    deterministic: bool = False,
) -> list[dict[str, float]]:
    """Run exactly ``episodes`` episodes (a fixed quota per env, so short episodes are not
    over-represented) and return one metrics dict per episode, in (env, episode) order."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    num_envs = max(1, min(num_envs, episodes))
    quota = [episodes // num_envs + (1 if i < episodes % num_envs else 0) for i in range(num_envs)]
    envs = make_vector_env(make_env, num_envs)
    gen = torch.Generator().manual_seed(int(seed))
    try:
        obs, _ = envs.reset(seed=[int(seed) * 10_007 + i for i in range(num_envs)])
        o = obs_to_tensors(obs)
        h = policy.initial_state(num_envs)
        masks = torch.zeros(num_envs)
        ret = np.zeros(num_envs)
        results: list[list[dict[str, float]]] = [[] for _ in range(num_envs)]
        while any(len(results[i]) < quota[i] for i in range(num_envs)):
            logits, _, h = policy.step({k: o[k] for k in policy.obs_keys}, h, masks)
            a = sample_actions(logits, gen, deterministic)
            obs, rew, term, trunc, infos = envs.step(a.numpy())
            ret += np.asarray(rew, dtype=np.float64)
            done = np.logical_or(term, trunc)
            for i in np.nonzero(done)[0]:
                if len(results[i]) < quota[i]:
                    ep = finished_episode_metrics(infos, int(i))
                    ep.update({"return": float(ret[i]), "env": int(i), "episode": len(results[i])})
                    results[i].append(ep)
                ret[i] = 0.0
            o = obs_to_tensors(obs)
            masks = torch.as_tensor(1.0 - done.astype(np.float32))
    finally:
        envs.close()
    return [ep for per_env in results for ep in per_env]


class PolicyActor:
    """Stateful ``obs -> action`` callable for one env (e.g. for rendering helpers): keeps the
    GRU state between calls; a new actor starts a new episode with a zero state."""

    def __init__(self, policy: NavPolicy, seed: int = 0, deterministic: bool = False) -> None:
        self.policy, self.deterministic = policy, deterministic
        self.generator = torch.Generator().manual_seed(int(seed))
        self.h = policy.initial_state(1)
        self.masks = torch.zeros(1)

    @torch.no_grad()
    def __call__(self, obs: dict[str, Any]) -> int:
        o = obs_to_tensors({k: np.asarray(obs[k])[None] for k in self.policy.obs_keys})
        logits, _, self.h = self.policy.step(o, self.h, self.masks)
        self.masks = torch.ones(1)
        return int(sample_actions(logits, self.generator, self.deterministic)[0])


@torch.no_grad()
def rollout_frames(
    policy: NavPolicy,
    env: gym.Env,
    seed: int,
    deterministic: bool = False,
    max_frames: int = 500,
) -> tuple[list[np.ndarray], dict[str, float]]:
    """One episode on a single ``render_mode="rgb_array"`` env: its frames and metrics."""
    actor = PolicyActor(policy, seed, deterministic)
    obs, _ = env.reset(seed=int(seed))
    frames = [np.asarray(env.render())]
    metrics: dict[str, float] = {}
    for _ in range(max_frames):
        obs, _, term, trunc, info = env.step(actor(obs))
        frames.append(np.asarray(env.render()))
        if term or trunc:
            metrics = {k: float(v) for k, v in dict(info.get("episode_metrics", {})).items()}
            break
    return frames, metrics


def summarize(episodes: Iterable[dict[str, float]], keys: Iterable[str]) -> dict[str, float]:
    """Mean and (population) std of each key over episodes: ``{key_mean, key_std}``."""
    eps = list(episodes)
    out: dict[str, float] = {}
    for k in keys:
        vals = np.asarray([ep[k] for ep in eps if k in ep], dtype=np.float64)
        out[f"{k}_mean"] = float(vals.mean()) if len(vals) else float("nan")
        out[f"{k}_std"] = float(vals.std()) if len(vals) else float("nan")
    return out
