"""Reports: summaries, tables, paired differences with block-bootstrap intervals."""

import numpy as np
import pandas as pd
import pytest

from tbro.report import (
    Column,
    block_bootstrap_ci,
    format_table,
    paired_differences,
    summarize,
)


def _results():
    rows = []
    for seed in (0, 1):
        for method, loss in (("eto", 10.0), ("e2e", 9.0), ("nominal", 12.0)):
            rows.append({"seed": seed, "set": "box", "method": method, "alpha": 0.1,
                         "task_loss": loss + seed, "mse": 1.0, "coverage": 0.9})
    return pd.DataFrame(rows)


def test_summary_and_table_by_hand():
    s = summarize(_results())
    r = s[s["method"] == "eto"].iloc[0]
    assert r["task_loss_mean"] == pytest.approx(10.5)
    assert r["task_loss_std"] == pytest.approx(np.std([10.0, 11.0], ddof=1))
    assert r["seeds"] == 2 and r["seed_list"] == "0,1"
    md = format_table(s, [Column("task_loss", "loss", ".2f")])
    assert "| box | eto | 0.1 | 10.50 ± 0.71 | 2 |" in md
    one = summarize(_results()[lambda d: d["seed"] == 0])
    assert "± n/a" in format_table(one)  # one seed: no std


def test_paired_differences_match_hand_computation(tmp_path):
    rng = np.random.default_rng(0)
    (tmp_path / "losses").mkdir()
    n = 50
    diffs = {}
    for seed in (0, 1):
        base = rng.normal(10, 2, n)
        d = rng.normal(-1.0, 0.5, n)
        diffs[seed] = d
        for method, loss in (("eto", base), ("e2e", base + d), ("nominal", base + 3)):
            pd.DataFrame({"index": range(n), "loss": loss}).to_csv(
                tmp_path / "losses" / f"{method}_box_a0.1_seed{seed}.csv", index=False)
    t = paired_differences(tmp_path, _results(), "eto").set_index("method")
    hand = np.mean([diffs[0].mean(), diffs[1].mean()])
    assert t.loc["e2e", "mean_diff"] == pytest.approx(hand)
    assert t.loc["e2e", "ci_lo"] < hand < t.loc["e2e", "ci_hi"] < 0
    assert t.loc["e2e", "better"] == pytest.approx(np.mean(np.r_[diffs[0], diffs[1]] < 0))
    assert t.loc["nominal", "mean_diff"] == pytest.approx(3.0)
    assert t.loc["nominal", "ci_lo"] == pytest.approx(3.0) and t.loc["nominal", "better"] == 0
    assert (t["members"] == n).all() and (t["seeds"] == 2).all()


def test_block_bootstrap_is_deterministic_and_wider_for_dependent_data():
    rng = np.random.default_rng(1)
    iid = rng.normal(size=(400, 1))
    walk = np.repeat(rng.normal(size=(40, 1)), 10, axis=0)  # blocks of 10 equal days
    assert block_bootstrap_ci(iid) == block_bootstrap_ci(iid)
    w_iid = np.diff(block_bootstrap_ci(walk, block=1))[0]
    w_blk = np.diff(block_bootstrap_ci(walk, block=10))[0]
    assert w_blk > 1.5 * w_iid  # ignoring the dependence would understate the uncertainty
    assert np.isnan(block_bootstrap_ci(iid[:1])[0])
