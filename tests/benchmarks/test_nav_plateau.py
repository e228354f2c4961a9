"""benchmarks/nav_plateau.py: window Success and the last-quarter gain hand-computed; the milestone
choice; the t-interval over seeds and the plateau rule; a curve without the columns is refused."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from nav_plateau import main, quarter_gains, summarise, window_success  # noqa: E402


def _curve(last: int = 2_100) -> pd.DataFrame:
    """Updates every 100 frames to ``last``; 2 episodes each, Success 0.2 up to frame 1500, then
    0.5, except one update at 2000 with 6 episodes at Success 1.0."""
    frames = np.arange(100, last + 1, 100)
    episodes = np.full(len(frames), 2.0)
    success = np.where(frames <= 1500, 0.2, 0.5)
    episodes[frames == 2000] = 6
    success[frames == 2000] = 1.0
    return pd.DataFrame({"frames": frames, "episodes": episodes, "ep_success": success})


def test_window_success_is_episode_weighted_over_the_half_open_window():
    s, n = window_success(_curve(), end=2000, window=200)   # updates 1900 (2 ep), 2000 (6 ep)
    assert n == 8 and s == pytest.approx((2 * 0.5 + 6 * 1.0) / 8)
    s, n = window_success(_curve(), end=1500, window=200)   # 1400, 1500 — not 1300
    assert n == 4 and s == pytest.approx(0.2)
    assert np.isnan(window_success(_curve(), end=50, window=10)[0])


def test_gains_at_every_reached_milestone_four_windows_long():
    rows = quarter_gains(_curve(), milestones=(400, 1000, 2000, 4000), window=200)
    # 400 is shorter than four windows, 4000 not reached
    assert [r["milestone"] for r in rows] == [1000, 2000]
    first, row = rows
    assert first["gain"] == pytest.approx(0.0)             # 0.2 before 750 and before 1000
    assert row["success_3q"] == pytest.approx(0.2)       # (1300, 1500]
    assert row["success_end"] == pytest.approx(7 / 8)
    assert row["gain"] == pytest.approx(7 / 8 - 0.2)
    assert row["se_end"] == pytest.approx(np.sqrt(7 / 8 * (1 / 8) / 8))
    # a window longer than a quarter of every reached milestone: no row
    assert quarter_gains(_curve(), milestones=(1000, 2000), window=600) == []
    assert quarter_gains(_curve(last=900), milestones=(1000,), window=200) == []


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="window"):
        quarter_gains(_curve(), window=0)
    with pytest.raises(ValueError, match="ep_success"):
        window_success(_curve().drop(columns="ep_success"), end=1000, window=100)


def test_summary_t_interval_and_plateau_rule():
    per_seed = pd.DataFrame({
        "task": "smon", "agent": "a", "milestone": 2000, "seed": [0, 1, 2],
        "success_3q": [0.1, 0.2, 0.3], "success_end": [0.11, 0.22, 0.30],
        "gain": [0.01, 0.02, 0.0], "se_end": 0.01})
    (r,) = summarise(per_seed, tol=0.03).itertuples()
    half = stats.t.ppf(0.975, 2) * np.std([0.01, 0.02, 0.0], ddof=1) / np.sqrt(3)
    assert r.gain == pytest.approx(0.01) and r.gain_hi == pytest.approx(0.01 + half)
    assert r.plateau and r.seeds == "0,1,2" and r.gains == "+0.010, +0.020, +0.000"
    assert not summarise(per_seed, tol=0.01).iloc[0]["plateau"]   # 0.01 is not below 0.01
    one = summarise(per_seed.iloc[:1], tol=0.03).iloc[0]
    assert np.isnan(one["gain_lo"]) and one["seeds"] == "0"


def test_main_writes_the_table(tmp_path: Path):
    run = tmp_path / "run"
    for cell in ("oraclemap_umon_seed0", "oraclemap_umon_seed1"):
        (run / cell).mkdir(parents=True)
        _curve().to_csv(run / cell / "learning_curve.csv", index=False)
    out = tmp_path / "plateau"
    assert main(["--run", str(run), "--milestones", "1000,2000", "--window", "200",
                 "--out", str(out)]) == 0
    md = out.with_suffix(".md").read_text()
    assert "| umon | oraclemap | 0.002M | 0,1 | 0.200 | 0.875 |" in md and "| no |" in md
    assert "| umon | oraclemap | 0.001M | 0,1 | 0.200 | 0.200 |" in md and "| yes |" in md
    assert len(pd.read_csv(out.with_suffix(".csv"))) == 2
