"""benchmarks/nav_episode_phases.py: episode-weighted window means, hand-computed; the m = 2
decomposition; a curve without the columns is refused."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from nav_episode_phases import main, phase_windows  # noqa: E402


def _curve(aux: bool = False) -> pd.DataFrame:
    d = {  # window (0, 100]: updates at 50 (3 episodes) and 100 (1); window (100, 200]: 150 (0)
        "frames": [50, 100, 150],
        "episodes": [3, 1, 0],
        "ep_goals_found": [0.0, 2.0, np.nan],
        "ep_steps": [4.0, 40.0, np.nan],
        "ep_success": [0.0, 1.0, np.nan],
        "ep_terminated": [1.0, 1.0, np.nan],
        "entropy": [0.5, 0.3, 0.2],
    }
    if aux:
        d |= {"aux_seen": [0.4, 0.2, 0.1], "aux_direction": [1.0, 0.5, 0.5]}
    return pd.DataFrame(d)


def test_episode_means_are_weighted_by_the_episodes_of_each_update():
    w = phase_windows(_curve(aux=True), windows=((0, 100), (100, 200)))
    a, b = w
    assert (a["updates"], a["episodes"]) == (2, 4)
    assert a["goals_found"] == pytest.approx(0.5)   # (3 * 0 + 1 * 2) / 4
    assert a["steps"] == pytest.approx(13.0)        # (3 * 4 + 40) / 4
    assert a["success"] == pytest.approx(0.25)
    assert a["wrong_found"] == pytest.approx(0.75)  # ended, not by success
    assert a["first_found"] == pytest.approx(0.25)  # m = 2: goals found - P(both)
    assert a["entropy"] == pytest.approx(0.4)       # an update mean, not episode-weighted
    assert a["aux_seen"] == pytest.approx(0.3)
    assert b["episodes"] == 0 and np.isnan(b["success"])  # no finished episode there
    assert b["entropy"] == pytest.approx(0.2)


def test_agents_without_aux_heads_get_nan_aux_columns():
    (a,) = phase_windows(_curve(), windows=((0, 100),))
    assert np.isnan(a["aux_seen"]) and np.isnan(a["aux_direction"])


def test_a_curve_without_episode_columns_is_refused():
    with pytest.raises(ValueError, match="ep_terminated"):
        phase_windows(_curve().drop(columns="ep_terminated"))


@pytest.mark.parametrize("m", [2, 3])
def test_main_writes_the_table_and_only_m2_gets_the_decomposition(tmp_path: Path, m: int):
    run = tmp_path / "run"
    for cell in ("oracleegomap_smon_seed0", "oracleegomap_smon_seed1"):
        (run / cell).mkdir(parents=True)
        _curve().to_csv(run / cell / "learning_curve.csv", index=False)
    assert main(["--run", str(run), "--m", str(m), "--out", str(tmp_path / "phases")]) == 0
    md = (tmp_path / "phases.md").read_text()
    assert "| smon | oracleegomap | (0M, 0.1M] | 2 |" in md
    assert ("second given first" in md) == (m == 2)
    rows = pd.read_csv(tmp_path / "phases.csv")
    assert sorted(rows["seed"].unique()) == [0, 1]
