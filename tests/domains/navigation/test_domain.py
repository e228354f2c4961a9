"""NavigationDomain: typed config errors, outputs of a tiny run, exact resume after a crash."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import torch

import tbro
from tbro_domains.navigation.agents import PPOTrainer
from tbro_domains.navigation.domain import NavigationConfig, NavigationDomain
from tbro_domains.navigation.evaluate import evaluate_run

torch.set_num_threads(1)

TINY = {
    "total_frames": 128,  # 4 updates of 2 envs x 16 steps
    "num_envs": 2,
    "rollout_len": 16,
    "num_minibatches": 1,
    "epochs": 1,
    "checkpoint_every": 2,
    "max_steps": 20,
    "eval_episodes": 4,
    "hidden": 16,
    "n_train_layouts": 2,
    "env_size": 9,
}


def tiny(**kw: object) -> NavigationDomain:
    return NavigationDomain.from_preset("quick", {**TINY, **kw})


def test_registered_under_its_name_with_both_presets() -> None:
    assert tbro.get_domain("navigation") is NavigationDomain
    for preset in ("quick", "full"):
        cfg = NavigationDomain.from_preset(preset).config
        assert isinstance(cfg, NavigationConfig)
    assert (
        NavigationDomain.from_preset("full").config.total_frames > NavigationConfig().total_frames
    )


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("agent", "oracle"),
        ("task", "mon"),
        ("m", 4),
        ("num_minibatches", 3),
        ("total_frames", 0),
        ("crop_size", 4),
        ("eval_splits", "test,holdout"),
        ("lr", 2.0),
        ("seeds", "1,1"),
        ("aux_clip", "both"),
    ],
)
def test_bad_config_value_names_the_key(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=key):
        NavigationDomain.from_preset("quick", {key: value})


def test_aux_clip_reaches_ppo_and_only_a_non_default_enters_the_resume_meta() -> None:
    sep = NavigationDomain.from_preset("quick", {"agent": "oracleegomap_aux",
                                                 "aux_clip": "separate"}).config
    assert sep.ppo().aux_clip == "separate" and sep.training_meta(0)["aux_clip"] == "separate"
    joint = NavigationDomain.from_preset("quick", {"agent": "oracleegomap_aux"}).config
    assert joint.ppo().aux_clip == "joint"
    assert "aux_clip" not in joint.training_meta(0)  # run folders from before the key resume


def test_unknown_config_key_is_an_error_naming_it() -> None:
    with pytest.raises(KeyError, match="total_frame"):
        NavigationDomain.from_preset("quick", {"total_frame": 10})


def test_cli_style_strings_are_coerced() -> None:
    cfg = NavigationDomain.from_preset(
        "quick", {"seeds": "0,1,2", "m": "2", "agent": "nomap"}
    ).config
    assert cfg.seeds == (0, 1, 2) and cfg.m == 2 and cfg.agent == "nomap"


def test_tiny_run_writes_every_output(tmp_path: Path) -> None:
    result = tiny(agent="oracleegomap_aux", eval_splits="test,test_family").run(
        tmp_path, progress=False
    )
    sd = tmp_path / "seed_0"
    for name in (
        "checkpoint.pt",
        "policy.pt",
        "learning_curve.csv",
        "eval_episodes.csv",
        "eval_metrics.json",
        "episode.png",
    ):
        assert (sd / name).exists(), name
    curve = pd.read_csv(sd / "learning_curve.csv")
    assert list(curve["update"]) == [1, 2, 3, 4] and list(curve["frames"]) == [32, 64, 96, 128]
    assert {"aux_seen", "aux_direction", "aux_distance", "policy_loss"} <= set(curve.columns)
    eps = pd.read_csv(sd / "eval_episodes.csv")
    assert sorted(eps["split"].unique()) == ["test", "test_family"]
    assert (eps.groupby("split").size() == 4).all()
    table = pd.read_csv(tmp_path / "metrics.csv")
    assert list(table["split"]) == ["test", "test_family"]
    for m in ("success", "progress", "spl", "ppl"):
        test = eps[eps["split"] == "test"][m]
        assert result["splits"]["test"][f"{m}_mean"] == pytest.approx(test.mean())
        assert 0.0 <= table[f"{m}_mean"].min() and table[f"{m}_mean"].max() <= 1.0
    assert "Success" in (tmp_path / "summary.md").read_text()
    assert json.loads((tmp_path / "config.json").read_text())["agent"] == "oracleegomap_aux"
    # re-evaluating the saved policy reproduces the stored evaluation exactly
    again = evaluate_run(tmp_path)
    stored = json.loads((sd / "eval_metrics.json").read_text())["metrics"]
    assert again["per_seed"][0] == stored
    other = evaluate_run(tmp_path, splits=("val",), episodes=3)
    assert other["aggregate"]["val"]["seeds"] == 1.0


def test_rerun_after_crash_resumes_to_identical_result(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ref = tiny(agent="oraclemap").run(tmp_path / "ref", progress=False)
    original = PPOTrainer.train_update

    def crash_after_update_3(self: PPOTrainer) -> dict[str, float]:
        row = original(self)
        if self.update_idx == 3:  # the checkpoint holds update 2; update 3 is lost
            raise RuntimeError("simulated interruption")
        return row

    monkeypatch.setattr(PPOTrainer, "train_update", crash_after_update_3)
    with pytest.raises(RuntimeError, match="simulated"):
        tiny(agent="oraclemap").run(tmp_path / "crash", progress=False)
    ckpt = torch.load(tmp_path / "crash" / "seed_0" / "checkpoint.pt", weights_only=False)
    assert ckpt["trainer"]["update_idx"] == 2
    monkeypatch.setattr(PPOTrainer, "train_update", original)
    resumed = tiny(agent="oraclemap").run(tmp_path / "crash", progress=False)
    a = torch.load(tmp_path / "ref" / "seed_0" / "policy.pt")
    b = torch.load(tmp_path / "crash" / "seed_0" / "policy.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert resumed == ref
    curve = pd.read_csv(tmp_path / "crash" / "seed_0" / "learning_curve.csv")
    assert list(curve["update"]) == [1, 2, 3, 4]
    # a finished run is not retrained, and a changed training key is refused, naming it
    assert tiny(agent="oraclemap").run(tmp_path / "crash", progress=False) == ref
    with pytest.raises(ValueError, match="lr"):
        tiny(agent="oraclemap", lr=5e-4).run(tmp_path / "crash", progress=False)


def test_run_config_reads_old_run_folders_as_rooms_layouts(tmp_path):
    """A run folder written before the house family existed has no layout_family: it was trained
    on rooms layouts and must be evaluated on them; a new folder keeps what it says."""
    import dataclasses
    import json

    from tbro_domains.navigation.domain import NavigationConfig
    from tbro_domains.navigation.evaluate import run_config

    saved = dataclasses.asdict(NavigationConfig())
    assert saved["layout_family"] == "house"
    old = {k: v for k, v in saved.items()
           if k not in ("layout_family", "visual_strides", "map_strides", "update_threads")}
    (tmp_path / "config.json").write_text(json.dumps(old))
    cfg = run_config(tmp_path)
    assert cfg.layout_family == "rooms"
    # the encoders of those runs, so their policy.pt loads
    assert cfg.policy().visual_strides == (2, 2, 1) and cfg.policy().map_strides == (1, 2, 2)
    (tmp_path / "config.json").write_text(json.dumps(saved))
    assert run_config(tmp_path).layout_family == "house"
    assert run_config(tmp_path).policy().map_strides == (2, 2)
    with pytest.raises(FileNotFoundError, match="not a navigation run folder"):
        run_config(tmp_path / "missing")
