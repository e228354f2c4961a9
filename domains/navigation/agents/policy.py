"""Recurrent actor-critic policies for the MultiON agents (NoMap, OracleMap, OracleEgoMap, +aux).

All agents share one architecture (MultiON's ``BaselineNet`` scaled for CPU): a small CNN over the
egocentric RGB-D view, a linear goal embedding (one-hot or multi-hot), an embedding of the previous
action, optionally a CNN over the egocentric map crop, a one-layer GRU, and linear actor / critic
heads. The ``+aux`` agent adds Marza et al.'s three auxiliary heads (seen / direction / distance) on
the GRU output. Shapes are read from the observation space, never hard-coded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces
from torch import Tensor, nn

from tbro_domains.navigation.agents.gru import masked_gru

#: agent name -> (the env's ``agent`` argument, uses a map input, has auxiliary heads)
AGENTS: dict[str, tuple[str, bool, bool]] = {
    "nomap": ("nomap", False, False),
    "oraclemap": ("oraclemap", True, False),
    "oracleegomap": ("oracleegomap", True, False),
    "oracleegomap_aux": ("oracleegomap", True, True),
}

N_DIRECTION_BINS = 12


#: index of the FOUND action (MultiON's action 0, also in the toy env)
FOUND_ACTION = 0


@dataclass(frozen=True)
class PolicyConfig:
    """Network sizes (MultiON uses 512/768 hidden and 256x256 images; these fit 2 CPU cores).

    ``found_logit_bias`` is the initial actor bias of FOUND. With the small actor init every
    logit starts near 0, so a bias of 0 would press FOUND (which ends the episode unless a goal
    is in reach) 25 % of the time and spend the first tens of thousands of frames unlearning
    it; -3 starts it at about 1.6 % (e^-3 / (e^-3 + 3)).

    ``visual_strides`` / ``map_strides`` are the strides of the 3x3 conv stacks over the RGB-D
    view and the map crop (one conv per entry: 16 then 32 channels). The default (2, 2) for
    both is the cheap encoder of ``benchmarks/nav_ppo_speed.py``; the first navigation
    baselines used (2, 2, 1) and (1, 2, 2), about twice the encoder time per frame (those
    runs' folders are evaluated with them, see ``evaluate.run_config``). ``channels_last``
    stores the conv weights channels-last (same function, faster oneDNN kernels on CPU);
    ``scripted_gru`` runs the update's GRU through :func:`~.gru.masked_gru` (same function as
    ``nn.GRU``, half the backward time on CPU; False: autograd through ``nn.GRU``).
    """

    hidden: int = 128
    visual_dim: int = 128
    map_dim: int = 128
    goal_dim: int = 32
    action_dim: int = 16
    distance_bins: int = 35
    found_logit_bias: float = -3.0
    visual_strides: tuple[int, ...] = (2, 2)
    map_strides: tuple[int, ...] = (2, 2)
    channels_last: bool = True
    scripted_gru: bool = True

    def __post_init__(self) -> None:
        for key in ("hidden", "visual_dim", "map_dim", "goal_dim", "action_dim", "distance_bins"):
            value = getattr(self, key)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"PolicyConfig.{key} must be a positive int, got {value!r}")
        bias = self.found_logit_bias
        if isinstance(bias, bool) or not isinstance(bias, int | float) or not np.isfinite(bias):
            raise ValueError(f"PolicyConfig.found_logit_bias must be a finite number, got {bias!r}")
        for key in ("visual_strides", "map_strides"):
            value = tuple(getattr(self, key))
            if not value or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value
            ):
                raise ValueError(
                    f"PolicyConfig.{key} must be a non-empty tuple of positive ints, got {value!r}"
                )
            object.__setattr__(self, key, value)


def agent_spec(agent: str) -> tuple[str, bool, bool]:
    """Return ``(env_agent, uses_map, has_aux)`` for an agent name; unknown names raise."""
    if agent not in AGENTS:
        raise ValueError(f"agent must be one of {sorted(AGENTS)}, got {agent!r}")
    return AGENTS[agent]


def _conv_encoder(
    in_ch: int, hw: tuple[int, int], out_dim: int, strides: tuple[int, ...],
    channels_last: bool = True,
) -> nn.Module:
    """3x3 conv stack (padding 1, so tiny inputs still work) + flatten + linear + ReLU."""
    layers: list[nn.Module] = []
    ch = in_ch
    for i, s in enumerate(strides):
        nxt = 16 if i == 0 else 32
        layers += [nn.Conv2d(ch, nxt, 3, stride=s, padding=1), nn.ReLU()]
        ch = nxt
    conv = nn.Sequential(*layers, nn.Flatten())
    with torch.no_grad():
        n_flat = conv(torch.zeros(1, in_ch, *hw)).shape[1]
    # channels-last conv weights: oneDNN's faster kernels for these small convs (about a
    # quarter less time forward + backward at the PPO minibatch size, nav_ppo_speed.py)
    if channels_last:
        conv.to(memory_format=torch.channels_last)
    return nn.Sequential(conv, nn.Linear(n_flat, out_dim), nn.ReLU())


class NavPolicy(nn.Module):
    """GRU actor-critic over MultiON's Dict observation.

    ``forward_seq`` processes (T, B) sequences with episode-start masks: the hidden state is
    multiplied by ``masks[t]`` before step t, so a 0 mask restarts the memory exactly at an episode
    boundary. ``step`` is the T = 1 case used while collecting rollouts. Inputs may live on the
    CPU: they are moved to the policy's device (``policy.to("cuda")`` runs it on a GPU), and the
    outputs stay there.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        n_actions: int,
        agent: str = "nomap",
        config: PolicyConfig | None = None,
    ) -> None:
        super().__init__()
        cfg = config or PolicyConfig()
        _, uses_map, has_aux = agent_spec(agent)
        self.agent, self.uses_map, self.has_aux, self.cfg = agent, uses_map, has_aux, cfg
        self.obs_keys: tuple[str, ...] = ("rgbd", "goal", "prev_action") + (
            ("map",) if uses_map else ()
        )
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(f"observation_space must be a gymnasium Dict, got {observation_space}")
        for key in self.obs_keys:
            if key not in observation_space.spaces:
                raise ValueError(f"observation_space lacks key {key!r} needed by agent {agent!r}")
        rgbd = observation_space["rgbd"].shape
        self.visual = _conv_encoder(rgbd[0], rgbd[1:], cfg.visual_dim, cfg.visual_strides,
                                    cfg.channels_last)
        self.goal = nn.Sequential(
            nn.Linear(observation_space["goal"].shape[0], cfg.goal_dim), nn.ReLU()
        )
        self.n_prev = int(observation_space["prev_action"].n)
        self.prev_action = nn.Embedding(self.n_prev, cfg.action_dim)
        in_dim = cfg.visual_dim + cfg.goal_dim + cfg.action_dim
        self.map: nn.Module | None = None
        if uses_map:
            mshape = observation_space["map"].shape
            self.map = _conv_encoder(mshape[0], mshape[1:], cfg.map_dim, cfg.map_strides,
                                     cfg.channels_last)
            in_dim += cfg.map_dim
        self.gru = nn.GRU(in_dim, cfg.hidden)
        self.actor = nn.Linear(cfg.hidden, n_actions)
        self.critic = nn.Linear(cfg.hidden, 1)
        self.aux_seen: nn.Linear | None = None
        self.aux_direction: nn.Linear | None = None
        self.aux_distance: nn.Linear | None = None
        if has_aux:
            self.aux_seen = nn.Linear(cfg.hidden, 2)
            self.aux_direction = nn.Linear(cfg.hidden, N_DIRECTION_BINS)
            self.aux_distance = nn.Linear(cfg.hidden, cfg.distance_bins)
        self._init_weights()

    def _init_weights(self) -> None:
        """Orthogonal GRU weights and a small actor init, as in habitat's RNNStateEncoder / PPO,
        plus the FOUND bias of ``PolicyConfig.found_logit_bias``."""
        for name, p in self.gru.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.zeros_(self.actor.bias)
        with torch.no_grad():
            self.actor.bias[FOUND_ACTION] = float(self.cfg.found_logit_bias)
        nn.init.orthogonal_(self.critic.weight)
        nn.init.zeros_(self.critic.bias)

    @property
    def hidden_size(self) -> int:
        return self.cfg.hidden

    @property
    def device(self) -> torch.device:
        """Where the parameters live; ``forward_seq`` moves its inputs there."""
        return self.actor.weight.device

    def initial_state(self, batch: int) -> Tensor:
        """Zero GRU state (B, hidden) on the policy's device."""
        return torch.zeros(batch, self.cfg.hidden, device=self.device)

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """Per-step features (N, in_dim) from a flat batch of observations."""
        parts = [
            self.visual(obs["rgbd"]),
            self.goal(obs["goal"]),
            self.prev_action(obs["prev_action"].long().clamp(0, self.n_prev - 1)),
        ]
        if self.map is not None:
            parts.append(self.map(obs["map"]))
        return torch.cat(parts, dim=-1)

    def _gru_seq(self, x: Tensor, h0: Tensor, masks: Tensor) -> tuple[Tensor, Tensor]:
        """Run the GRU over (T, B, D) with resets where ``masks`` is 0. With gradients (the PPO
        update) on CPU: :func:`masked_gru`, the same function with a cheaper backward; else the
        segments between resets go through ``nn.GRU`` calls (cuDNN on a GPU)."""
        if (self.cfg.scripted_gru and torch.is_grad_enabled() and x.device.type == "cpu"
                and x.shape[0] > 1):
            out = masked_gru(self.gru, x, h0, masks)
            return out, out[-1]
        T = x.shape[0]
        has_zero = (masks[1:] == 0).any(dim=-1).nonzero().squeeze(-1) + 1
        bounds = [0] + has_zero.tolist() + [T]
        h = h0.unsqueeze(0)
        outs = []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            h = h * masks[a].view(1, -1, 1)
            out, h = self.gru(x[a:b], h)
            outs.append(out)
        return torch.cat(outs, dim=0), h.squeeze(0)

    def forward_seq(
        self, obs: dict[str, Tensor], h0: Tensor, masks: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Sequences: obs values (T, B, ...), h0 (B, H), masks (T, B) ->
        logits (T, B, A), values (T, B), features (T, B, H), final hidden (B, H)."""
        T, B = masks.shape
        dev = self.device
        masks, h0 = masks.to(dev), h0.to(dev)
        flat = {k: v.reshape(T * B, *v.shape[2:]).to(dev) for k, v in obs.items()}
        x = self.encode(flat).view(T, B, -1)
        feats, h_last = self._gru_seq(x, h0, masks)
        return self.actor(feats), self.critic(feats).squeeze(-1), feats, h_last

    def step(
        self, obs: dict[str, Tensor], h: Tensor, masks: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """One step for N envs: obs (N, ...), h (N, H), masks (N,) -> logits, values, new h."""
        logits, values, _, h_new = self.forward_seq(
            {k: v.unsqueeze(0) for k, v in obs.items()}, h, masks.unsqueeze(0)
        )
        return logits[0], values[0], h_new

    def aux_logits(self, feats: Tensor) -> dict[str, Tensor]:
        """Auxiliary-head logits on GRU features; empty for agents without aux heads."""
        if not self.has_aux:
            return {}
        assert self.aux_seen is not None and self.aux_direction is not None
        assert self.aux_distance is not None
        return {
            "seen": self.aux_seen(feats),
            "direction": self.aux_direction(feats),
            "distance": self.aux_distance(feats),
        }


def obs_to_tensors(obs: dict[str, np.ndarray]) -> dict[str, Tensor]:
    """Batched numpy observation dict -> tensors (float32; ``prev_action`` as int64)."""
    out: dict[str, Tensor] = {}
    for k, v in obs.items():
        arr = np.asarray(v)
        if k == "prev_action":
            out[k] = torch.as_tensor(arr.astype(np.int64))
        else:
            out[k] = torch.as_tensor(arr, dtype=torch.float32)
    return out
