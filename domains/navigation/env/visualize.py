"""Episode strips for people: egocentric RGB, depth and top-down view per step, one PNG."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tbro_domains.navigation.env.multion import MultiONEnv


def _upscale(img: np.ndarray, height: int) -> np.ndarray:
    """Nearest-neighbour resize of an (h, w, 3) uint8 image to the given height."""
    factor = max(1, int(round(height / img.shape[0])))
    return np.repeat(np.repeat(img, factor, axis=0), factor, axis=1)


def _fit(img: np.ndarray, height: int, width: int) -> np.ndarray:
    out = np.full((height, width, 3), 255, dtype=np.uint8)
    h, w = min(height, img.shape[0]), min(width, img.shape[1])
    out[:h, :w] = img[:h, :w]
    return out


def frame_panel(env: MultiONEnv, obs: dict[str, Any], tile_size: int = 8) -> np.ndarray:
    """One column of a strip: egocentric RGB over depth over the top-down map (uint8 RGB)."""
    rgbd = obs["rgbd"]
    rgb = (np.transpose(rgbd[:3], (1, 2, 0)) * 255).round().astype(np.uint8)
    depth = (np.repeat(rgbd[3][..., None], 3, axis=2) * 255).round().astype(np.uint8)
    top = env.top_down(tile_size=tile_size, fog=True)
    width = top.shape[1]
    ego = _upscale(rgb, max(rgb.shape[0], width * rgb.shape[0] // rgb.shape[1]))
    dep = _upscale(depth, ego.shape[0])
    parts = [_fit(ego, ego.shape[0], width), _fit(dep, dep.shape[0], width), top]
    return np.concatenate(parts, axis=0)


def save_strip(panels: Sequence[np.ndarray], path: str | Path) -> Path:
    """Write equal-height uint8 RGB panels side by side (4-pixel white gaps) as a PNG,
    atomically (temporary file + rename), and return the path."""
    from PIL import Image

    gap = np.full((panels[0].shape[0], 4, 3), 255, dtype=np.uint8)
    strip = np.concatenate([p for panel in panels for p in (panel, gap)][:-1], axis=1)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    try:
        Image.fromarray(strip).save(tmp)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def save_episode_strip(
    env: MultiONEnv,
    path: str | Path,
    actions: Sequence[int] | None = None,
    policy: Callable[[dict[str, Any]], int] | None = None,
    seed: int | None = None,
    max_frames: int = 16,
    every: int = 1,
    tile_size: int = 8,
) -> Path:
    """Run one episode (scripted ``actions``, a ``policy(obs) -> action``, or random actions)
    and write every ``every``-th frame, up to ``max_frames``, side by side to a PNG."""
    base = getattr(env, "unwrapped", env)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    panels = [frame_panel(base, obs, tile_size)]
    t = 0
    while len(panels) < max_frames:
        if actions is not None:
            if t >= len(actions):
                break
            a = int(actions[t])
        elif policy is not None:
            a = int(policy(obs))
        else:
            a = int(rng.integers(1, 4))
        obs, _, terminated, truncated, _ = env.step(a)
        t += 1
        if t % every == 0 or terminated or truncated:
            panels.append(frame_panel(base, obs, tile_size))
        if terminated or truncated:
            break
    return save_strip(panels, path)
