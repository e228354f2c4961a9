"""A tiny MultiON-shaped environment for testing the agents without the real simulator.

A 1-D corridor of ``length`` cells with one goal: the agent turns (2 = face left, 3 = face right),
moves forward (1) and calls FOUND (0), which succeeds on the goal cell and otherwise ends the
episode, as in MultiON. Observations, info keys, rewards and episode metrics have the same
structure as ``tbro/MultiON-v0`` (``rgbd`` / ``goal`` / ``prev_action`` / ``map``,
``info["privileged"]``, ``info["episode_metrics"]``), so PPO, the auxiliary losses and the
vector-env handling can be checked quickly. The task is learnable in a few thousand frames.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ToyNavEnv(gym.Env):
    """Corridor stand-in for MultiON (single goal; S-MON semantics)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        length: int = 7,
        k: int = 3,
        max_steps: int = 20,
        map_size: int = 5,
        render_mode: str | None = None,
    ) -> None:
        if length < 2 or k < 1 or max_steps < 1 or map_size < 1 or map_size % 2 == 0:
            raise ValueError("ToyNavEnv needs length >= 2, k >= 1, max_steps >= 1, odd map_size")
        self.length, self.k, self.max_steps, self.map_size = length, k, max_steps, map_size
        self.render_mode = render_mode
        self.observation_space = spaces.Dict(
            {
                "rgbd": spaces.Box(0.0, 1.0, (4, 4, length), np.float32),
                "goal": spaces.Box(0.0, 1.0, (k,), np.float32),
                "prev_action": spaces.Discrete(5),
                "map": spaces.Box(0.0, 1.0, (2, map_size, map_size), np.float32),
            }
        )
        self.action_space = spaces.Discrete(4)

    def _obs(self) -> dict[str, Any]:
        rgbd = np.zeros((4, 4, self.length), np.float32)
        rgbd[0, :, self.x] = 1.0
        rgbd[1, :, self.g] = 1.0
        rgbd[2] = 1.0 if self.h > 0 else 0.0
        goal = np.zeros(self.k, np.float32)
        goal[self.cat] = 1.0
        mp = np.zeros((2, self.map_size, self.map_size), np.float32)
        c = self.map_size // 2
        off = int(np.clip((self.g - self.x) * self.h, -c, c))
        mp[0, c - off, c] = 1.0  # goal ahead (up) or behind (down), heading-up frame
        mp[1, c, c] = 1.0
        return {"rgbd": rgbd, "goal": goal, "prev_action": self.prev, "map": mp}

    def _info(self) -> dict[str, Any]:
        d = abs(self.g - self.x)
        return {
            "privileged": {
                "goal_positions": np.array([self.g]),
                "current_goal": self.cat,
                "distance": float(d),
                "seen": int(d <= 2),
                "direction": 0 if (self.g - self.x) * self.h >= 0 else 6,
                "distance_bin": int(d),
            }
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        self.x, self.g = (int(v) for v in rng.choice(self.length, size=2, replace=False))
        self.h = int(rng.choice([-1, 1]))
        self.cat = int(rng.integers(self.k))
        self.prev = 4
        self.t = 0
        self.path = 0
        self.found = False
        self.start_dist = abs(self.g - self.x)
        return self._obs(), self._info()

    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        a = int(action)
        d_prev = abs(self.g - self.x)
        reward = -0.01
        terminated = False
        found = False
        if a == 0:
            terminated = True
            found = self.x == self.g
            reward += 3.0 if found else 0.0
        elif a == 1:
            nx = int(np.clip(self.x + self.h, 0, self.length - 1))
            self.path += int(nx != self.x)
            self.x = nx
        elif a == 2:
            self.h = -1
        elif a == 3:
            self.h = 1
        else:
            raise ValueError(f"action must be in 0..3, got {action!r}")
        reward += 0.25 * (d_prev - abs(self.g - self.x))
        self.t += 1
        self.prev = a
        truncated = not terminated and self.t >= self.max_steps
        self.found = found
        info = self._info()
        if terminated or truncated:
            info["episode_metrics"] = self.current_episode_metrics()
        return self._obs(), reward, terminated, truncated, info

    def current_episode_metrics(self) -> dict[str, float]:
        """The episode's metrics so far (final once it has ended), as MultiONEnv's."""
        s = float(self.found)
        g = float(self.start_dist)
        eff = g / max(g, float(self.path)) if g > 0 else 1.0
        return {
            "success": s,
            "progress": s,
            "spl": s * eff,
            "ppl": s * eff,
            "length": float(self.path),
            "goals_found": s,
            "steps": float(self.t),
        }

    def render(self) -> np.ndarray:
        img = np.full((8, 8 * self.length, 3), 40, np.uint8)
        img[:, 8 * self.g : 8 * self.g + 8] = (0, 160, 0)
        img[2:6, 8 * self.x + 2 : 8 * self.x + 6] = (220, 30, 30)
        return img
