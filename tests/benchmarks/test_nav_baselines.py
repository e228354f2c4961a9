"""benchmarks/nav_baselines.py: NeuRO arms under the baselines' protocol, without changing the
baselines' config (so their committed checkpoints and rows stay resumable), and a tiny run of a
baseline and a NeuRO arm end to end."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import nav_baselines  # noqa: E402

from tbro.provenance import config_hash  # noqa: E402
from tbro_domains.navigation.agents.neuro import NeuroConfig  # noqa: E402


def _args(argv: list[str]):
    """The script's parsed defaults (``main``'s parser) with ``argv``."""
    old = sys.argv
    captured = {}

    def stop(args):
        captured["args"] = args
        raise SystemExit(0)

    sys.argv = ["nav_baselines.py", *argv, "--table-only"]
    orig = nav_baselines.write_report
    nav_baselines.write_report = stop
    try:
        with pytest.raises(SystemExit):
            nav_baselines.main()
    finally:
        nav_baselines.write_report = orig
        sys.argv = old
    return captured["args"]


def test_baselines_get_no_extra_config_and_neuro_arms_their_settings():
    assert nav_baselines.resolve_agent("oracleegomap", 4) == ("oracleegomap", None, {})
    base, neuro, extra = nav_baselines.resolve_agent("neuro_realized", 3)
    assert base == "neuro"
    assert isinstance(neuro, NeuroConfig)
    assert (neuro.plan_every, neuro.task_objective, neuro.aggregator) == (3, "realized",
                                                                         "weighted")
    assert extra == {"neuro": {"task_objective": "realized", "aggregator": "weighted"},
                     "plan_every": 3}
    with pytest.raises(ValueError, match="--agents: unknown agent 'neuroo'"):
        nav_baselines.resolve_agent("neuroo", 4)


def test_default_baseline_config_hash_is_that_of_the_committed_rows():
    """The committed baseline rows (and their checkpoints' meta) were written by the
    baseline-only script: its default setting must hash the same today."""
    path = ROOT / "benchmarks" / "results" / "nav_baselines.csv"
    rows = list(csv.DictReader(open(path, newline="", encoding="utf-8")))
    assert rows
    args = _args([])
    for r in rows:
        cfg = {**nav_baselines.setting(args), "agent": r["agent"], "task": r["task"]}
        assert config_hash(cfg) == r["config_hash"], r["agent"]


def test_unknown_agent_is_refused_before_training(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["nav_baselines.py", "--agents", "oracleegomap,nope",
                                      "--out", str(tmp_path / "t.csv")])
    with pytest.raises(ValueError, match="unknown agent 'nope'"):
        nav_baselines.main()
    assert not (tmp_path / "t.csv").exists()


def test_a_baseline_and_a_neuro_arm_train_and_evaluate(tmp_path: Path, monkeypatch):
    out = tmp_path / "t.csv"
    monkeypatch.setattr(sys, "argv", [
        "nav_baselines.py", "--agents", "oracleegomap,neuro_realized", "--tasks", "smon",
        "--seeds", "0", "--milestones", "320", "--m", "1", "--size", "11", "--num-envs", "4",
        "--rollout-len", "8", "--eval-episodes", "2", "--max-steps", "50", "--out", str(out)])
    nav_baselines.main()
    rows = list(csv.DictReader(open(out, newline="", encoding="utf-8")))
    assert sorted((r["agent"], r["split"]) for r in rows) == [
        ("neuro_realized", "test"), ("neuro_realized", "test_family"),
        ("oracleegomap", "test"), ("oracleegomap", "test_family")]
    assert {int(r["frames"]) for r in rows} == {320}
    neuro = [r for r in rows if r["agent"] == "neuro_realized"]
    assert all(0.0 <= float(r["coverage_last10"]) <= 1.0 for r in neuro)
    assert all(r["plan_every"] == "4" for r in neuro)
    assert all(r["coverage_last10"] == "" for r in rows if r["agent"] == "oracleegomap")
    assert len({r["config_hash"] for r in rows}) == 2
    run = tmp_path / "t_run"
    assert (run / "neuro_realized_smon_seed0" / "policy_320.pt").exists()
    table = out.with_suffix(".md").read_text()
    assert "NeuRO (realized task loss)" in table and "OracleEgoMap" in table
    # a second call skips the finished cells (every milestone is in the CSV)
    nav_baselines.main()
    assert len(list(csv.DictReader(open(out, newline="", encoding="utf-8")))) == 4


def test_curve_bins_are_episode_weighted_and_know_where_every_seed_has_reached():
    def row(seed: str, frames: int, episodes: int, success: float) -> dict[str, str]:
        return {"seed": seed, "frames": str(frames), "episodes": str(episodes),
                "ep_success": str(success)}

    rows = [row("0", 50, 1, 1.0), row("1", 60, 3, 0.0),   # bin 0: both seeds, (1 + 0) / 4
            row("0", 150, 2, 0.5),                          # bin 1: seed 0 only
            row("1", 250, 0, float("nan"))]                 # bin 2: a row without episodes
    x, y, full = nav_baselines.binned_curve(rows, np.array([0.0, 100.0, 200.0, 300.0]))
    assert x.tolist() == [50.0, 150.0, 250.0]
    assert y[0] == pytest.approx(0.25) and y[1] == pytest.approx(0.5) and np.isnan(y[2])
    assert full.tolist() == [True, False, False]


def test_the_curves_plot_is_written_when_some_seeds_have_gone_further(tmp_path: Path):
    rows = [{"task": t, "agent": "oracleegomap", "seed": s, "frames": str(f), "episodes": "2",
             "ep_success": "0.5"} for t in ("smon", "umon") for s, top in (("0", 400), ("1", 200))
            for f in range(50, top, 50)]
    nav_baselines.plot_curves(rows, tmp_path / "c.png", bins=4)
    assert (tmp_path / "c.png").stat().st_size > 0
