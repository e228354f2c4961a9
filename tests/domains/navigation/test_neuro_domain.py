"""``tbro run navigation --set agent=neuro``: the baselines' outputs, a rerun that skips the
finished seed, re-evaluation from the run folder, and baseline run folders unaffected."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import torch

from tbro_domains.navigation.domain import NEURO_KEYS, NavigationConfig, NavigationDomain
from tbro_domains.navigation.evaluate import evaluate_run

torch.set_num_threads(1)

TINY = {
    "total_frames": 64,  # 2 updates of 2 envs x 16 steps
    "num_envs": 2,
    "rollout_len": 16,
    "num_minibatches": 1,
    "epochs": 1,
    "checkpoint_every": 1,
    "max_steps": 20,
    "eval_episodes": 2,
    "hidden": 16,
    "n_train_layouts": 2,
    "env_size": 9,
    "crop_size": 7,
}


def test_neuro_run_writes_the_baseline_outputs_and_resumes(tmp_path: Path) -> None:
    dom = NavigationDomain.from_preset("quick", {**TINY, "agent": "neuro", "task": "umon"})
    result = dom.run(tmp_path, progress=False)
    sd = tmp_path / "seed_0"
    for name in ("checkpoint.pt", "policy.pt", "learning_curve.csv", "eval_episodes.csv",
                 "eval_metrics.json", "episode.png"):
        assert (sd / name).exists(), name
    curve = pd.read_csv(sd / "learning_curve.csv")
    assert list(curve["update"]) == [1, 2]
    assert {"coverage", "calib_q", "prediction_loss", "task_policy_loss",
            "gvm_env_weight"} <= set(curve.columns)
    assert "| neuro | umon |" in (tmp_path / "summary.md").read_text()
    assert result["agent"] == "neuro"
    # a finished run is not retrained; the saved policy (with its calibrated q) re-evaluates
    # to the stored numbers
    assert dom.run(tmp_path, progress=False) == result
    again = evaluate_run(tmp_path)
    assert again["per_seed"][0] == json.loads((sd / "eval_metrics.json").read_text())["metrics"]
    policy = torch.load(sd / "policy.pt", weights_only=True)
    assert torch.isfinite(policy["q"]) and "picnn.y_ref" in policy


def test_neuro_keys_are_validated_and_stay_out_of_baseline_metas() -> None:
    base = NavigationConfig()
    assert not set(NEURO_KEYS) & set(base.training_meta(0))
    neuro = NavigationConfig(agent="neuro", task_weight=0.1)
    assert neuro.training_meta(0)["task_weight"] == 0.1
    assert neuro.neuro().task_weight == 0.1 and neuro.neuro().variant is None
    assert neuro.neuro().act_smoothed  # the default: PPO's ratio is 1 at an update's start
    assert not NavigationConfig(agent="neuro", act_planner="game").neuro().act_smoothed
    assert NavigationConfig(agent="neuro", ablation="eto").neuro().ablation == "eto"
    assert NavigationConfig(agent="neuro", task_objective="realized").neuro().task_objective \
        == "realized"
    with pytest.raises(ValueError, match="task_weight"):
        NavigationConfig(agent="neuro", task_weight=1.5)
    with pytest.raises(ValueError, match="plan_E"):
        NavigationConfig(agent="neuro", plan_E=17)
    with pytest.raises(ValueError, match="'device'"):
        NavigationConfig(agent="neuro", device="cuda")
    with pytest.raises(ValueError, match="'agent'"):
        NavigationConfig(agent="neuro2")
