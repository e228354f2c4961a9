"""MultiON metrics against hand-computed values."""

import math

import numpy as np
import pytest

from tbro_domains.navigation.metrics import (
    EpisodeRecord,
    average_metrics,
    episode_metrics,
    make_record,
    route_length,
    shortest_route,
)

PAIR2 = np.array([[0.0, 4.0], [4.0, 0.0]])


def test_smon_perfect_route_gives_spl_one():
    rec = make_record("smon", [5.0, 7.0], PAIR2, [0, 1], [5, 9], 9, steps=12)
    assert rec.geodesic_total == 9.0 and rec.subgoal_geodesics == (5.0, 9.0)
    out = episode_metrics(rec)
    assert out == {"success": 1.0, "progress": 1.0, "spl": 1.0, "ppl": 1.0,
                   "length": 9.0, "goals_found": 2.0, "steps": 12.0}


def test_smon_detour_gives_exact_ratio():
    rec = make_record("smon", [5.0, 7.0], PAIR2, [0, 1], [6, 12], 12, steps=20)
    out = episode_metrics(rec)
    assert out["spl"] == pytest.approx(9 / 12)
    assert out["ppl"] == pytest.approx(9 / 12)  # PPL = SPL on success


def test_path_shorter_than_geodesic_is_capped_at_one():
    # Success radius lets the agent stop short of the object's point: max() caps the ratio.
    rec = make_record("smon", [5.0], np.zeros((1, 1)), [0], [4], 4, steps=5)
    assert episode_metrics(rec)["spl"] == 1.0


def test_wrong_found_progress_and_ppl():
    rec = make_record("smon", [5.0, 7.0], PAIR2, [0], [7], 10, steps=11)
    out = episode_metrics(rec)
    assert out["success"] == 0.0 and out["spl"] == 0.0
    assert out["progress"] == 0.5
    # PPL uses the path length at the last correct FOUND (7), not the episode's (10).
    assert out["ppl"] == pytest.approx(0.5 * 5 / 7)


def test_nothing_found_gives_zero_ppl():
    rec = make_record("smon", [5.0, 7.0], PAIR2, [], [], 3, steps=3)
    out = episode_metrics(rec)
    assert out["ppl"] == 0.0 and out["progress"] == 0.0 and out["goals_found"] == 0.0


def test_umon_uses_shortest_visiting_order():
    start = [10.0, 3.0]
    pair = np.array([[0.0, 8.0], [8.0, 0.0]])
    # Listed order 0 -> 1 costs 18; the shortest order 1 -> 0 costs 11.
    rec = make_record("umon", start, pair, [1, 0], [3, 11], 11, steps=15)
    assert rec.geodesic_total == 11.0
    assert rec.subgoal_geodesics == (3.0, 11.0)
    assert episode_metrics(rec)["spl"] == 1.0
    smon_like = route_length(start, pair, [0, 1])
    assert smon_like == 18.0


def test_umon_ppl_uses_shortest_route_over_found_subset():
    start = [10.0, 3.0, 6.0]
    pair = np.array([[0.0, 8.0, 2.0], [8.0, 0.0, 9.0], [2.0, 9.0, 0.0]])
    # Found goals {0, 2} in the order 0, 2; the best route over {0, 2} is 2 -> 0: 6 + 2 = 8.
    rec = make_record("umon", start, pair, [0, 2], [10, 14], 20, steps=30)
    assert rec.geodesic_found == 8.0
    out = episode_metrics(rec)
    assert out["ppl"] == pytest.approx((2 / 3) * 8 / 14)
    # All three: best order by brute force.
    best = min(route_length(start, pair, p) for p in
               [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)])
    assert rec.geodesic_total == best == shortest_route(start, pair, range(3))[0]


def test_average_metrics_means_and_count():
    a = make_record("smon", [5.0, 7.0], PAIR2, [0, 1], [5, 9], 9, steps=12)
    b = make_record("smon", [5.0, 7.0], PAIR2, [0], [10], 10, steps=11)
    avg = average_metrics([a, b])
    assert avg["episodes"] == 2.0
    assert avg["success"] == 0.5
    assert avg["progress"] == 0.75
    assert avg["spl"] == 0.5
    assert avg["ppl"] == pytest.approx((1.0 + 0.5 * 5 / 10) / 2)
    assert avg["steps"] == 11.5
    assert average_metrics([episode_metrics(a)])["spl"] == 1.0


def test_invalid_inputs_raise():
    with pytest.raises(ValueError, match="records"):
        average_metrics([])
    with pytest.raises(ValueError, match="S-MON"):
        make_record("smon", [5.0, 7.0], PAIR2, [1], [3], 3, steps=3)
    with pytest.raises(ValueError, match="task"):
        make_record("xmon", [5.0], np.zeros((1, 1)), [], [], 0, steps=0)
    with pytest.raises(ValueError, match="pairwise"):
        make_record("smon", [5.0, 7.0], np.zeros((3, 3)), [], [], 0, steps=0)
    with pytest.raises(ValueError, match="geodesic_total"):
        EpisodeRecord("smon", 1, 0, math.inf, 0.0, 0.0, 0.0, 0)
