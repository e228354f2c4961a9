"""benchmarks/neuro_pilot.py's paired interval over seeds: Student-t, and none where it would be
degenerate."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from neuro_pilot import paired_interval  # noqa: E402


def test_interval_is_the_student_t_interval_over_seeds():
    diffs = [-0.12, 0.03, -0.30, 0.05, -0.08]
    lo, hi = stats.t.interval(0.95, len(diffs) - 1, loc=np.mean(diffs), scale=stats.sem(diffs))
    assert paired_interval(diffs) == f"{np.mean(diffs):+.3f} [{lo:+.3f}, {hi:+.3f}]"


@pytest.mark.parametrize(("diffs", "why"), [([0.1], "one seed"),
                                            ([-0.02, -0.02, -0.02], "all seeds equal")])
def test_no_interval_where_it_would_be_degenerate(diffs: list[float], why: str):
    assert paired_interval(diffs) == f"{diffs[0]:+.3f} (no interval: {why})"
