"""benchmarks/nav_baselines_summary.py: the plateau status rule on hand-made gains; means, stds and
the common milestone hand-computed on a fake CSV; the largest paired milestone picked; bad input
refused; and the committed summary regenerates from the committed files and is what the README
shows."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
from nav_baselines_summary import main, markdown, paired, plateau_status, standing  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def _gains(*calls: tuple[int, bool]) -> pd.DataFrame:
    return pd.DataFrame([{"milestone": m, "gain": 0.01 if ok else 0.1, "gain_lo": -0.1,
                          "gain_hi": 0.2, "plateau": ok} for m, ok in calls])


def test_a_plateau_needs_the_rule_at_the_next_doubling_too():
    m = 1_000_000
    assert plateau_status(_gains((4 * m, False), (8 * m, True)))[0] == \
        "rule met at 8M, unconfirmed"
    assert plateau_status(_gains((4 * m, True), (8 * m, True)))[0] == "yes, from 4M (held at 8M)"
    # a slow stretch at 1M that did not hold at 2M is not a plateau
    assert plateau_status(_gains((m, True), (2 * m, False), (4 * m, False)))[0] == "no"
    assert plateau_status(_gains((m, True), (2 * m, False), (4 * m, True), (8 * m, True)))[0] \
        == "yes, from 4M (held at 8M)"
    status, gain, lo, hi = plateau_status(_gains((2 * m, False), (4 * m, True)))
    assert status == "rule met at 4M, unconfirmed" and (gain, lo, hi) == (0.01, -0.1, 0.2)
    assert plateau_status(_gains())[0] == "—"


def _row(agent: str, seed: int, milestone: int, split: str, success: float) -> dict:
    return {"agent": agent, "task": "umon", "seed": seed, "milestone": milestone, "split": split,
            "success_mean": success, "spl_mean": success / 2,
            "train_success_window": success + 0.1, "commit": "abc"}


def test_standing_takes_the_largest_milestone_every_seed_reached():
    rows = pd.DataFrame([
        _row("nomap", 0, 4, "test", 0.2), _row("nomap", 0, 4, "test_family", 0.1),
        _row("nomap", 1, 4, "test", 0.4), _row("nomap", 1, 4, "test_family", 0.3),
        _row("nomap", 0, 8, "test", 0.9), _row("nomap", 0, 8, "test_family", 0.9),  # seed 1 not
        _row("neuro_x", 0, 4, "test", 0.5),  # not a baseline: left out
    ])
    plateau = pd.DataFrame([{"task": "umon", "agent": "nomap", "milestone": 4, "seeds": "0,1",
                             "gain": 0.05, "gain_lo": 0.0, "gain_hi": 0.1, "plateau": False}])
    t = standing(rows, plateau, [0, 1])
    assert len(t) == 1
    r = t.iloc[0]
    assert r["milestone"] == 4 and r["seeds"] == "0,1"
    assert r["test_success"] == pytest.approx(0.3) and r["test_success_std"] == pytest.approx(0.1)
    assert r["family_success"] == pytest.approx(0.2)
    assert r["test_spl"] == pytest.approx(0.15) and r["train"] == pytest.approx(0.4)
    assert r["plateau"] == "no" and r["gain"] == pytest.approx(0.05)
    # plateau rows of another seed set do not count
    t = standing(rows, plateau.assign(seeds="0,1,2"), [0, 1])
    assert t.iloc[0]["plateau"] == "—" and np.isnan(t.iloc[0]["gain"])


def _pair_file(path: Path, d: float) -> None:
    rows = [{"split": s, "metric": m, "per_seed": [d, d], "mean": d, "ci_lo": d - 0.01,
             "ci_hi": d + 0.01, "t_lo": d - 0.1, "t_hi": d + 0.1}
            for s in ("test", "test_family") for m in ("success", "spl", "progress")]
    path.write_text(json.dumps({"rows": rows, "commit": "abc"}))


def test_paired_takes_the_largest_milestone_and_reads_no_suffix_as_2m(tmp_path):
    _pair_file(tmp_path / "nav_paired_nomap_vs_oracleegomap_smon.json", 0.1)
    _pair_file(tmp_path / "nav_paired_nomap_vs_oracleegomap_smon_4m.json", 0.2)
    _pair_file(tmp_path / "nav_paired_oraclemap_vs_oracleegomap_smon.json", -0.3)
    _pair_file(tmp_path / "nav_paired_neuro_vs_oracleegomap_smon_8m.json", 0.9)  # not a baseline
    t = paired(tmp_path).set_index("agent")
    assert sorted(t.index) == ["nomap", "oraclemap"]
    assert t.loc["nomap", "milestone"] == 4_000_000
    assert t.loc["nomap", "test_success_mean"] == pytest.approx(0.2)
    assert t.loc["oraclemap", "milestone"] == 2_000_000
    assert t.loc["oraclemap", "family_success_t_lo"] == pytest.approx(-0.4)
    md = markdown(pd.DataFrame(), paired(tmp_path), [0, 1])
    assert "| S-MON | OracleMap | 2M | −0.300, −0.300 | −0.300 [−0.310, −0.290] |" in md


def test_bad_input_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--results", str(tmp_path)])
    assert "has no nav_baselines.csv" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--seeds", "0,x"])
    assert "--seeds" in capsys.readouterr().err


def test_committed_summary_regenerates_and_the_readme_shows_it(tmp_path):
    main(["--out", str(tmp_path / "s")])
    committed = (RESULTS / "nav_baselines_summary.md").read_text(encoding="utf-8")
    assert (tmp_path / "s.md").read_text(encoding="utf-8") == committed
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    rows = [line for line in committed.splitlines() if line.startswith("| ")]
    assert len(rows) >= 4
    missing = [line for line in rows if line not in readme]
    assert missing == []


def test_an_m1_table_follows_where_its_csv_exists(tmp_path):
    def csv(name: str, success: float) -> None:
        pd.DataFrame([_row("oracleegomap", s, 4_000_000, split, success + 0.1 * s)
                      for s in (0, 1, 2) for split in ("test", "test_family")]
                     ).to_csv(tmp_path / name, index=False)

    def gains(name: str, ok: bool) -> None:
        (tmp_path / name).write_text(json.dumps([{
            "task": "umon", "agent": "oracleegomap", "milestone": m, "seeds": "0,1,2",
            "gain": 0.01 if ok else 0.2, "gain_lo": 0.0, "gain_hi": 0.3, "plateau": ok}
            for m in (2_000_000, 4_000_000)]))

    csv("nav_baselines.csv", 0.5)
    gains("nav_plateau.json", False)
    main(["--results", str(tmp_path)])
    md = (tmp_path / "nav_baselines_summary.md").read_text(encoding="utf-8")
    assert "m = 1" not in md and md.count("| U-MON | OracleEgoMap |") == 1
    csv("nav_baselines_m1.csv", 0.8)  # no nav_plateau_m1.json yet: no status
    main(["--results", str(tmp_path)])
    md = (tmp_path / "nav_baselines_summary.md").read_text(encoding="utf-8")
    m1 = md.split("With m = 1 goal (")[1]
    assert "| U-MON | OracleEgoMap | 4M | 1.000 ± 0.082 | 0.900 ± 0.082 |" in m1
    assert m1.rstrip().splitlines()[-3].endswith("| — [—, —] | — |")
    gains("nav_plateau_m1.json", True)
    main(["--results", str(tmp_path)])
    m1 = (tmp_path / "nav_baselines_summary.md").read_text(encoding="utf-8").split("m = 1 goal")[1]
    assert "| +0.010 [+0.000, +0.300] | yes, from 2M (held at 4M) |" in m1
    data = json.loads((tmp_path / "nav_baselines_summary.json").read_text(encoding="utf-8"))
    assert [r["test_success"] for r in data["standing_m1"]] == [pytest.approx(0.9)]
    assert [r["test_success"] for r in data["standing"]] == [pytest.approx(0.6)]
