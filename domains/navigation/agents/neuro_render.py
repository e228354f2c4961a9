"""The NeuRO agent's episode strip: each frame's views with the planner's belief heatmap below.

The heatmap is nature's worst-case location distribution ``m_i*`` of the decision taken on that
frame (the paper's Fig. 4), for the first remaining target: the ``E × E`` egocentric planning
grid, heading up like the map crop (agent's cell outlined), and a bar for the outside cell; white
is 0, red is 1. Frames where the agent did not plan get a grey heatmap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tbro_domains.navigation.agents.neuro_acting import NeuroActor
from tbro_domains.navigation.env.multion import MultiONEnv
from tbro_domains.navigation.env.visualize import frame_panel, save_strip


def belief_heatmap(belief: np.ndarray, E: int, width: int) -> np.ndarray:
    """(h, width, 3) uint8 image of a distribution over the ``E² + 1`` planning cells."""
    belief = np.asarray(belief, dtype=float)
    if belief.shape != (E * E + 1,):
        raise ValueError(f"belief must have shape ({E * E + 1},), got {belief.shape}")
    side = max(1, width // E)
    if not np.isfinite(belief).all():
        return np.full((side * E + side // 2, width, 3), 160, dtype=np.uint8)
    v = np.clip(belief, 0.0, 1.0)

    def colour(p: float) -> np.ndarray:
        return np.array([255, 255 * (1 - p), 255 * (1 - p)]).round().astype(np.uint8)

    img = np.full((side * E + side // 2, width, 3), 255, dtype=np.uint8)
    for cell in range(E * E):
        r, c = divmod(cell, E)
        img[r * side : (r + 1) * side, c * side : (c + 1) * side] = colour(v[cell])
    a = E // 2
    img[a * side, a * side : (a + 1) * side] = 0  # outline the agent's cell
    img[(a + 1) * side - 1, a * side : (a + 1) * side] = 0
    img[a * side : (a + 1) * side, a * side] = 0
    img[a * side : (a + 1) * side, (a + 1) * side - 1] = 0
    img[side * E + 2 :, :] = colour(v[E * E])  # the outside cell's bar
    return img


def save_neuro_episode_strip(env: MultiONEnv, actor: NeuroActor, path: str | Path,
                             seed: int | None = None, max_frames: int = 24, every: int = 2,
                             tile_size: int = 8) -> Path:
    """Run one episode with ``actor`` and write every ``every``-th frame, up to ``max_frames``,
    side by side to a PNG, each above the belief heatmap of the decision taken on it."""
    base = getattr(env, "unwrapped", env)
    E = actor.policy.neuro.E
    obs, _ = env.reset(seed=seed)
    panels = []
    t, done = 0, False
    while len(panels) < max_frames:
        view = frame_panel(base, obs, tile_size)
        if done:
            heat = belief_heatmap(np.full(E * E + 1, np.nan), E, view.shape[1])
        else:
            a = actor(obs)
            heat = belief_heatmap(actor.last_beliefs[0], E, view.shape[1])
        if t % every == 0 or done:
            panels.append(np.concatenate([view, heat], axis=0))
        if done:
            break
        obs, _, terminated, truncated, _ = env.step(a)
        done = bool(terminated or truncated)
        t += 1
    return save_strip(panels, path)
