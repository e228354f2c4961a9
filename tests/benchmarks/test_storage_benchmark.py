"""benchmarks/storage_benchmark.py's publishing: the paired tables cover every row of the
benchmark CSV, also the cells of earlier commands with another grid (the bug: they covered only
the last command's grid, so adding seeds at one α dropped the other α from the tables)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from storage_benchmark import day_draw_caption, publish  # noqa: E402

from tbro.report import loss_file  # noqa: E402


def test_paired_tables_cover_every_row_of_the_csv_not_only_the_last_grid(tmp_path: Path):
    run_dir = tmp_path / "bench_run"
    (run_dir / "losses").mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows, diffs = [], {}
    for alpha in (0.05, 0.1):
        per_seed = []
        for seed in (0, 1):
            base = rng.normal(size=12)
            shift = 1.0 + alpha * 10 + seed  # known per-seed difference eto − nominal
            for method, loss in (("nominal", base), ("eto", base + shift)):
                pd.DataFrame({"member": range(12), "loss": loss}).to_csv(
                    loss_file(run_dir, method, "box_add", alpha, seed), index=False)
                rows.append({"seed": seed, "set": "box_add", "method": method, "alpha": alpha,
                             "task_loss": float(loss.mean()), "coverage": 0.9, "mse": 1.0,
                             "q": 0.5, "failed": 0, "extra_perfect_foresight": -3.0,
                             "extra_price_rmse": 1.0, "extra_q_guard_frac": 0.0,
                             "extra_bound_hit_frac": 0.0})
            per_seed.append(shift)
        diffs[alpha] = float(np.mean(per_seed))
    csv_path = tmp_path / "bench.csv"
    pd.DataFrame(rows).to_csv(csv_path, index=False)
    last_grid = [(m, "box_add", 0.1, s) for s in (0, 1) for m in ("eto", "nominal")]
    # the run folder's own results hold only the last command's grid (as the runner writes it)
    pd.DataFrame([r for r in rows if r["alpha"] == 0.1]).to_csv(run_dir / "results.csv",
                                                                 index=False)
    publish(run_dir, csv_path, last_grid, shuffle=False)
    paired = pd.read_csv(tmp_path / "bench_paired_vs_nominal.csv")
    eto = paired[paired["method"] == "eto"].set_index("alpha")
    assert sorted(eto.index) == [0.05, 0.1]
    for alpha, d in diffs.items():
        assert eto.loc[alpha, "mean_diff"] == pytest.approx(d)
        assert eto.loc[alpha, "seeds"] == 2


@pytest.mark.parametrize(("shuffle", "overrides", "words"), [
    (False, {}, "chronological test days shared by all seeds"),
    (True, {}, "one draw shared by all seeds"),
    (True, {"shuffle_test_seed": 7}, "one draw shared by all seeds"),
    (True, {"shuffle_test_seed": None}, "each seed its own draw"),
])
def test_paired_caption_says_how_the_test_days_were_drawn(shuffle, overrides, words):
    assert words in day_draw_caption(shuffle, overrides)
