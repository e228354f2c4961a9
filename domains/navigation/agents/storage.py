"""Rollout storage for recurrent PPO: GAE returns and sequence-preserving minibatches.

Conventions (T steps, N envs):

- ``masks[t, i] = 0`` when observation t of env i is the first of an episode, so the GRU state is
  zeroed *before* step t; ``dones[t, i] = 1`` when the action at step t ended the episode.
- Truncated episodes (step limit) are bootstrapped by the collector, which adds ``γ·V(final_obs)``
  to the last reward; ``dones`` then cuts GAE as for termination.
- Minibatches are split by environment, so every minibatch holds whole T-step sequences with the
  GRU state recorded at the rollout start (habitat's ``recurrent_generator``).
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from gymnasium import spaces
from torch import Tensor


def compute_gae(
    rewards: Tensor,
    values: Tensor,
    dones: Tensor,
    last_value: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """Generalised advantage estimation over (T, N) tensors.

    ``delta_t = r_t + γ (1 - done_t) V_{t+1} - V_t``, ``A_t = delta_t + γλ (1 - done_t) A_{t+1}``,
    with ``V_T = last_value``; returns ``(advantages, returns = advantages + values)``.
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    gae = torch.zeros_like(last_value)
    next_v = last_value
    for t in range(T - 1, -1, -1):
        nonterminal = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_v * nonterminal - values[t]
        gae = delta + gamma * lam * nonterminal * gae
        adv[t] = gae
        next_v = values[t]
    return adv, adv + values


class RolloutStorage:
    """Fixed-size (T, N) buffer of observations, actions, values, rewards, masks and aux labels."""

    def __init__(
        self,
        T: int,
        N: int,
        observation_space: spaces.Dict,
        obs_keys: tuple[str, ...],
        hidden: int,
    ) -> None:
        self.T, self.N = T, N
        self.obs: dict[str, Tensor] = {}
        for k in obs_keys:
            sp = observation_space[k]
            if isinstance(sp, spaces.Discrete):
                self.obs[k] = torch.zeros(T, N, dtype=torch.long)
            else:
                self.obs[k] = torch.zeros(T, N, *sp.shape, dtype=torch.float32)
        self.h0 = torch.zeros(N, hidden)
        self.actions = torch.zeros(T, N, dtype=torch.long)
        self.logprobs = torch.zeros(T, N)
        self.values = torch.zeros(T, N)
        self.rewards = torch.zeros(T, N)
        self.masks = torch.ones(T, N)
        self.dones = torch.zeros(T, N)
        self.aux_valid = torch.zeros(T, N, dtype=torch.bool)
        self.aux_seen = torch.zeros(T, N, dtype=torch.long)
        self.aux_direction = torch.zeros(T, N, dtype=torch.long)
        self.aux_distance = torch.zeros(T, N, dtype=torch.long)
        self.last_value = torch.zeros(N)
        self.advantages = torch.zeros(T, N)
        self.returns = torch.zeros(T, N)

    def insert_obs(self, t: int, obs: dict[str, Tensor], masks: Tensor) -> None:
        """Store observation t (N, ...) and its episode-start masks (N,)."""
        for k, buf in self.obs.items():
            buf[t] = obs[k]
        self.masks[t] = masks

    def compute_returns(self, gamma: float, lam: float) -> None:
        """Fill ``advantages`` and ``returns`` with GAE(γ, λ)."""
        self.advantages, self.returns = compute_gae(
            self.rewards, self.values, self.dones, self.last_value, gamma, lam
        )

    def minibatches(
        self, num_minibatches: int, generator: torch.Generator | None = None
    ) -> Iterator[dict[str, Tensor | dict[str, Tensor]]]:
        """Yield ``num_minibatches`` dicts, each with whole (T, N/num_minibatches) sequences.

        Environments are shuffled with ``generator`` and partitioned; time order is untouched.
        """
        if num_minibatches < 1 or self.N % num_minibatches != 0:
            raise ValueError(
                f"num_minibatches ({num_minibatches}) must divide the number of envs ({self.N})"
            )
        perm = torch.randperm(self.N, generator=generator)
        size = self.N // num_minibatches
        for j in range(num_minibatches):
            idx = perm[j * size : (j + 1) * size]
            yield {
                "env_idx": idx,
                "obs": {k: v[:, idx] for k, v in self.obs.items()},
                "h0": self.h0[idx],
                "actions": self.actions[:, idx],
                "logprobs": self.logprobs[:, idx],
                "values": self.values[:, idx],
                "masks": self.masks[:, idx],
                "advantages": self.advantages[:, idx],
                "returns": self.returns[:, idx],
                "aux_valid": self.aux_valid[:, idx],
                "aux_seen": self.aux_seen[:, idx],
                "aux_direction": self.aux_direction[:, idx],
                "aux_distance": self.aux_distance[:, idx],
            }
