"""Re-evaluate the trained policies of a ``tbro run navigation`` folder on any split.

    python -m tbro_domains.navigation.evaluate RUN_DIR [--splits test,test_family] [--episodes 200]

With the run's own splits, episode count and seeds this reproduces ``seed_S/eval_metrics.json``
exactly (evaluation is seeded by ``10_000 + seed``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch

from tbro.config import from_dict
from tbro_domains.navigation.domain import NavigationConfig
from tbro_domains.navigation.train import (
    METRICS,
    NEURO_AGENT,
    aggregate_seeds,
    build_policy,
    evaluate_splits,
    make_env_factory,
)


def run_config(run_dir: str | Path) -> NavigationConfig:
    """The :class:`NavigationConfig` a run folder was trained with (``config.json``). Folders
    written before the ``"house"`` layout family existed have no ``layout_family``: they were
    trained on ``"rooms"`` layouts, so that is what they are evaluated on; folders from before
    the encoder strides were configurable have none and used (2, 2, 1) / (1, 2, 2)."""
    cfg_path = Path(run_dir) / "config.json"
    if not cfg_path.exists():
        raise FileNotFoundError(f"{cfg_path} not found: not a navigation run folder")
    saved = json.loads(cfg_path.read_text())
    saved.setdefault("layout_family", "rooms")
    saved.setdefault("visual_strides", [2, 2, 1])
    saved.setdefault("map_strides", [1, 2, 2])
    return from_dict(NavigationConfig, saved)


def evaluate_run(
    run_dir: Path,
    splits: tuple[str, ...] | None = None,
    episodes: int | None = None,
    deterministic: bool | None = None,
) -> dict[str, Any]:
    """Per-seed and across-seed metrics of every ``seed_S/policy.pt`` in ``run_dir``."""
    torch.set_num_threads(1)
    run_dir = Path(run_dir)
    cfg = run_config(run_dir)
    splits = tuple(splits or cfg.eval_splits)
    episodes = int(episodes or cfg.eval_episodes)
    det = cfg.eval_deterministic if deterministic is None else deterministic
    common = dict(
        m=cfg.m,
        k=cfg.k,
        max_steps=cfg.max_steps,
        crop_size=cfg.crop_size,
        env_kwargs={
            "size": cfg.env_size, "n_train_layouts": cfg.n_train_layouts,
            "layout_family": cfg.layout_family,
        },
    )
    factories = {s: make_env_factory(cfg.agent, cfg.task, split=s, **common) for s in splits}
    per_seed: dict[int, dict[str, dict[str, float]]] = {}
    for seed in cfg.seeds:
        weights = run_dir / f"seed_{seed}" / "policy.pt"
        if not weights.exists():
            raise FileNotFoundError(f"{weights} not found: seed {seed} has not finished training")
        neuro = cfg.neuro() if cfg.agent == NEURO_AGENT else None
        policy = build_policy(cfg.agent, factories[splits[0]], cfg.policy(), seed, cfg.device,
                              neuro=neuro)
        policy.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        policy.eval()
        _, summary = evaluate_splits(
            policy,
            factories,
            episodes,
            seed=10_000 + seed,
            num_envs=min(8, episodes),
            deterministic=det,
        )
        per_seed[seed] = summary
    return {"per_seed": per_seed, "aggregate": aggregate_seeds(list(per_seed.values()))}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("--splits", default=None, help="comma-separated (default: the run's)")
    p.add_argument("--episodes", type=int, default=None, help="per seed and split")
    p.add_argument("--deterministic", action=argparse.BooleanOptionalAction, default=None)
    args = p.parse_args(argv)
    splits = tuple(args.splits.split(",")) if args.splits else None
    out = evaluate_run(args.run_dir, splits, args.episodes, args.deterministic)
    for split, row in out["aggregate"].items():
        cells = "  ".join(
            f"{m} {row[f'{m}_mean']:.3f} ± {row[f'{m}_seed_std']:.3f}" for m in METRICS
        )
        print(f"{split:12s} seeds {int(row['seeds'])}  {cells}")
    return out


if __name__ == "__main__":
    main()
