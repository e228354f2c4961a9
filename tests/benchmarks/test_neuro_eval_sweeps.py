"""benchmarks/neuro_eval_sweeps.py and what it rests on: ``evaluate_neuro``'s set statistics
(coverage, prediction error) and threshold override, ``recalibrated_threshold``, and the
script's reproduction check, configurations and resume."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import tbro
from tbro_domains.navigation.agents import PolicyConfig
from tbro_domains.navigation.agents.neuro import NeuroConfig, NeuroPolicy
from tbro_domains.navigation.agents.neuro_acting import evaluate_neuro, recalibrated_threshold
from tbro_domains.navigation.train import build_policy, make_env_factory

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import nav_paired  # noqa: E402
import neuro_eval_sweeps as sweeps  # noqa: E402

torch.set_num_threads(1)
SMALL = PolicyConfig(hidden=16, visual_dim=16, map_dim=16, goal_dim=4, action_dim=4)


def factory(task: str = "smon", m: int = 2):
    return make_env_factory("neuro", task, m=m, k=3, split="train", max_steps=10, crop_size=7,
                            env_kwargs={"size": 9, "n_train_layouts": 2})


@pytest.fixture(scope="module")
def policy() -> NeuroPolicy:
    env = factory()()
    torch.manual_seed(0)
    pol = NeuroPolicy(env.observation_space, 4, SMALL, NeuroConfig(picnn_hidden=8))
    env.close()
    return pol


def test_set_counts_are_the_pairs_coverage_and_argmin_errors(policy):
    """One env, so every step belongs to a counted episode: the episodes' pair counts add up to
    the collected pairs, ``covered`` counts the pairs whose score is ≤ q and ``pred_errors``
    those whose lowest-score cell is not the true one, recomputed by hand."""
    pairs: list = []
    eps = evaluate_neuro(policy, factory(), episodes=3, num_envs=1, seed=0, q=0.05, pairs=pairs)
    x = torch.cat([p[0] for p in pairs])
    c = torch.cat([p[1] for p in pairs])
    assert len(c) == sum(e["pairs"] for e in eps) > 0
    with torch.no_grad():
        s = policy.cell_scores(x)
    assert sum(e["covered"] for e in eps) == int((s.gather(1, c[:, None])[:, 0] <= 0.05).sum())
    assert sum(e["pred_errors"] for e in eps) == int((s.argmin(1) != c).sum())
    # the whole simplex covers every true cell; a threshold below every score covers none
    for q, want in ((math.inf, 1.0), (-1e9, 0.0)):
        e2 = evaluate_neuro(policy, factory(), episodes=2, num_envs=2, seed=0, q=q)
        assert sum(e["covered"] for e in e2) == want * sum(e["pairs"] for e in e2)
    with pytest.raises(ValueError, match="q must be a number"):
        evaluate_neuro(policy, factory(), 1, 1, q=float("nan"))


def test_the_q_override_is_the_threshold_the_agent_acts_with(policy):
    """``q = policy.q`` gives the default evaluation exactly; another q another one."""
    policy.q.fill_(0.05)
    base = evaluate_neuro(policy, factory(), 4, 2, seed=3)
    same = evaluate_neuro(policy, factory(), 4, 2, seed=3, q=0.05)
    assert base == same
    policy.q.fill_(math.inf)


def test_recalibrated_threshold_is_the_conformal_quantile_of_the_pairs_scores(policy):
    pairs: list = []
    evaluate_neuro(policy, factory(), 4, 2, seed=1, pairs=pairs)
    x = torch.cat([p[0] for p in pairs])
    c = torch.cat([p[1] for p in pairs])
    with torch.no_grad():
        s = policy.score(x, c).double()
    for alpha in (0.1, 0.3):
        q = recalibrated_threshold(policy, pairs, alpha)
        assert q == pytest.approx(float(tbro.conformal_quantile(s, alpha, warn=False)))
        assert float((s <= q).double().mean()) >= 1 - alpha
    with pytest.raises(ValueError, match="pairs is empty"):
        recalibrated_threshold(policy, [], 0.1)


def test_configurations_skip_what_is_the_trained_agent_itself():
    assert sweeps.configurations(2, [0.1], ["s_mon_star", "s_mon_sharp"], [1, 2], "s_mon_star") \
        == [("trained", ""), ("alpha", "0.1"), ("variant", "s_mon_sharp"), ("m", "1")]
    assert sweeps.configurations(2, [0.1], ["s_mon_sharp"], [1, 3], None) == \
        [("trained", ""), ("m", "1"), ("m", "3")]


def _write_cell(tmp_path: Path, success: float) -> Path:
    """A fake nav_baselines CSV + run folder holding one NeuRO milestone policy."""
    csv_path = tmp_path / "nav.csv"
    run = tmp_path / "nav_run" / "neuro_realized_smon_seed0"
    run.mkdir(parents=True, exist_ok=True)
    base, neuro = nav_paired.resolve("neuro_realized", 4)
    make = make_env_factory(base, "smon", m=2, k=3, split="train", max_steps=6,
                            crop_size=nav_paired.CROP_SIZE,
                            env_kwargs={"size": 9, "n_train_layouts": nav_paired.N_TRAIN_LAYOUTS,
                                        "layout_family": "house"})
    pol = build_policy(base, make, PolicyConfig(hidden=nav_paired.HIDDEN), 0, neuro=neuro)
    pol.q.fill_(0.0)
    torch.save(pol.state_dict(), run / "policy_100.pt")
    brun = tmp_path / "nav_run" / "oracleegomap_smon_seed0"
    brun.mkdir(parents=True, exist_ok=True)
    bmake = make_env_factory("oracleegomap", "smon", m=2, k=3, split="train", max_steps=6,
                             crop_size=nav_paired.CROP_SIZE, env_kwargs={"size": 9})
    bpol = build_policy("oracleegomap", bmake, PolicyConfig(hidden=nav_paired.HIDDEN), 0)
    torch.save(bpol.state_dict(), brun / "policy_100.pt")
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, ["agent", "task", "seed", "milestone", "m", "k", "max_steps",
                               "size", "layout_family", "split", "eval_episodes",
                               "success_mean", "commit", "code_hash"])
        w.writeheader()
        for agent in ("neuro_realized", "oracleegomap"):
            for split in sweeps.SPLITS:
                w.writerow({"agent": agent, "task": "smon", "seed": 0, "milestone": 100,
                            "m": 2, "k": 3, "max_steps": 6, "size": 9, "layout_family": "house",
                            "split": split, "eval_episodes": 4,
                            "success_mean": success if agent != "oracleegomap" else 0.0,
                            "commit": "abc", "code_hash": "def"})
    return csv_path


def test_script_checks_the_trained_row_runs_every_configuration_and_resumes(tmp_path,
                                                                            monkeypatch):
    args = ["--agent", "neuro_realized", "--task", "smon", "--seeds", "0", "--milestone", "100",
            "--calib-episodes", "2", "--alphas", "0.1,0.5", "--eval-m", "1,2",
            "--splits", "test", "--out", str(tmp_path / "sweep"), "--baseline", "oracleegomap"]
    # a CSV whose Success the policy does not reproduce: refused, nothing written
    wrong = _write_cell(tmp_path, 0.5)
    with pytest.raises(SystemExit, match="re-evaluation gives"):
        sweeps.main(["--csv", str(wrong), *args])
    assert not (tmp_path / "sweep_episodes.csv").exists()
    # the true Success (episodes of evaluate_splits' seed 1000 + seed, 8 envs)
    pol, base, env_args = sweeps.load_cell("neuro_realized", "smon", 0, 100,
                                           {"m": "2", "k": "3", "max_steps": "6", "size": "9",
                                            "layout_family": "house"}, tmp_path / "nav_run", 4)
    ok = np.mean([e["success"] for e in evaluate_neuro(
        pol, make_env_factory(base, "smon", split="test", **env_args), 4, 8, seed=1000)])
    right = _write_cell(tmp_path, float(ok))
    args += ["--baseline-csv", str(right)]
    assert sweeps.main(["--csv", str(right), *args]) == 0
    with (tmp_path / "sweep_episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    got = {(r["config"], r["value"]) for r in rows if r["agent"] == "neuro_realized"}
    assert got == {("trained", ""), ("alpha", "0.1"), ("alpha", "0.5"),
                   ("variant", "s_mon_sharp"), ("m", "1")}
    assert {(r["config"], r["value"]) for r in rows if r["agent"] == "oracleegomap"} == \
        {("trained", ""), ("m", "1")}  # the baseline has no sets and no planner to vary
    assert all(len([r for r in rows if (r["agent"], r["config"], r["value"]) == (a, *k)]) == 4
               for a in ("neuro_realized", "oracleegomap") for k in got
               if a == "neuro_realized" or k[0] in ("trained", "m"))
    qs = {r["value"]: float(r["q"]) for r in rows if r["config"] == "alpha"}
    assert qs["0.5"] <= qs["0.1"]  # a larger α, a smaller set
    assert {float(r["q"]) for r in rows
            if r["config"] == "trained" and r["agent"] == "neuro_realized"} == {0.0}
    md = (tmp_path / "sweep.md").read_text()
    assert "| test | neuro_realized | alpha = 0.1 | 1 |" in md
    line = next(ln for ln in md.splitlines() if ln.startswith("| test | neuro_realized | m = 1"))
    assert line.split("|")[-2].strip().startswith(("+", "-"))  # paired against the baseline
    # resume: every (configuration, split) is done, so nothing is evaluated again
    monkeypatch.setattr(sweeps, "evaluate_config", lambda *a, **k: pytest.fail("re-evaluated"))
    assert sweeps.main(["--csv", str(right), *args]) == 0
