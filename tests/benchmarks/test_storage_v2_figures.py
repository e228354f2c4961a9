"""benchmarks/storage_v2_figures.py: the overview's numbers are the rows' own means and stds over
seeds (the online rows included), it refuses mixed code versions and duplicates, and it draws
both figures."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from storage_v2_figures import (  # noqa: E402
    _seed_list,
    load_set,
    main,
    overview,
    parse_tables,
    protocol,
    protocol_markdown,
    statement,
    statement_markdown,
)


def rows(kind: str, code: str = "c0de", seeds: tuple[int, ...] = (0, 1, 2)) -> pd.DataFrame:
    """A benchmark table's rows: every method at α 0.1 and 0.2, task loss and coverage made
    from (method, α, seed) so the expected means are known."""
    out = []
    for a in (0.1, 0.2):
        for i, m in enumerate(("oracle", "nominal", "eto", "e2e")):
            for s in seeds:
                out.append({"seed": s, "set": kind, "method": m, "alpha": a,
                            "task_loss": -10.0 * i - s - a, "coverage": 1 - a + 0.01 * s,
                            "failed": False, "code_hash": code, "commit": "abcdef123456"})
    return pd.DataFrame(out)


def online_rows(kind: str, code: str = "c0de") -> pd.DataFrame:
    return pd.DataFrame([{"seed": s, "set": kind, "method": "e2e_online", "alpha": 0.1,
                          "task_loss": -5.0 * s, "coverage": 0.9 - 0.02 * s, "failed": False,
                          "code_hash": code, "commit": "abcdef123456"} for s in (0, 1, 2)])


def test_overview_equals_hand_computed_means(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    rows("box_add").to_csv(csv, index=False)
    online_rows("box_add").to_csv(tmp_path / "t_online.csv", index=False)
    table = overview({"box_add": csv})
    e2e = table[(table.method == "e2e") & (table.alpha == 0.1)].iloc[0]
    assert e2e.seeds == 3
    assert e2e.task_loss == pytest.approx(np.mean([-30 - s - 0.1 for s in (0, 1, 2)]))
    assert e2e.task_loss_std == pytest.approx(1.0)
    assert e2e.coverage == pytest.approx(0.91)
    on = table[table.method == "e2e_online"].iloc[0]
    assert on.task_loss == pytest.approx(-5.0) and on.coverage == pytest.approx(0.88)
    assert on.coverage_std == pytest.approx(0.02)
    # methods without a set have no coverage; the order follows METHOD_ORDER
    assert np.isnan(table[table.method == "nominal"].coverage).all()
    assert list(table[table.alpha == 0.1].method) == ["oracle", "nominal", "eto", "e2e",
                                                      "e2e_online"]
    assert set(table.commit) == {"abcdef1234"}


def test_other_sets_and_failed_rows_are_left_out(tmp_path: Path) -> None:
    df = pd.concat([rows("box_add"), rows("picnn", code="other")])
    df.loc[(df.set == "box_add") & (df.seed == 2), "failed"] = True
    csv = tmp_path / "t.csv"
    df.to_csv(csv, index=False)
    got = load_set("box_add", csv)
    assert set(got.set) == {"box_add"} and set(got.seed) == {0, 1}


def test_refuses_mixed_code_versions(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    rows("box_add").to_csv(csv, index=False)
    online_rows("box_add", code="newer").to_csv(tmp_path / "t_online.csv", index=False)
    with pytest.raises(SystemExit, match="2 code versions"):
        load_set("box_add", csv)


def test_refuses_duplicates_missing_and_bad_spec(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    df = rows("box_add")
    pd.concat([df, df.iloc[:1]]).to_csv(csv, index=False)
    with pytest.raises(SystemExit, match="duplicate"):
        load_set("box_add", csv)
    with pytest.raises(SystemExit, match="not found"):
        load_set("box_add", tmp_path / "missing.csv")
    with pytest.raises(SystemExit, match="no finished rows"):
        rows("picnn").to_csv(csv, index=False)
        load_set("box_add", csv)
    with pytest.raises(SystemExit, match="SET=CSV"):
        parse_tables(["box_add"])


def test_main_writes_table_and_figures(tmp_path: Path) -> None:
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    rows("box_add").to_csv(a, index=False)
    rows("picnn", code="other").to_csv(b, index=False)  # another set may be another commit
    prefix = tmp_path / "out" / "v2"
    assert main(["--table", f"box_add={a}", "--table", f"picnn={b}",
                 "--out-prefix", str(prefix)]) == 0
    for suffix in ("_overview.md", "_overview.csv", "_overview.json", "_protocol.md",
                   "_task_loss_vs_alpha.png", "_coverage_vs_alpha.png"):
        assert (prefix.parent / f"v2{suffix}").stat().st_size > 0
    md = (prefix.parent / "v2_overview.md").read_text()
    assert "| picnn | `abcdef1234` | 0.2 | e2e | 3 |" in md


def test_protocol_lists_what_is_missing(tmp_path: Path) -> None:
    # seeds 0-2 of oracle / nominal / eto / e2e at 0.1 and 0.2, e2e_online at 0.1 only
    # (seeds 0-2), no eto_online: no seed is complete and everything not there is listed
    csv = tmp_path / "t.csv"
    rows("box_add").to_csv(csv, index=False)
    online_rows("box_add").to_csv(tmp_path / "t_online.csv", index=False)
    got = protocol({"box_add": csv}, {0.1: 4, 0.2: 2, 0.05: 1}).set_index("alpha")
    assert list(got["required"]) == [1, 4, 2] and (got["complete"] == 0).all()
    assert got.loc[0.1, "missing"] == ("oracle: 3; nominal: 3; eto: 3; eto_online: 0-3; "
                                       "e2e: 3; e2e_online: 3")
    # seeds beyond the requirement that some method has are listed too
    assert got.loc[0.2, "missing"] == "eto_online: 0-2; e2e_online: 0-2"
    assert got.loc[0.05, "missing"].startswith("oracle: 0; nominal: 0;")
    # with every method present the seeds are complete and nothing is missing
    full = pd.concat([rows("box_add")] + [rows("box_add").assign(method=m)
                                          for m in ("eto_online", "e2e_online")])
    full = full.drop_duplicates(["method", "alpha", "seed"])
    full.to_csv(csv, index=False)
    (tmp_path / "t_online.csv").unlink()
    ok = protocol({"box_add": csv}, {0.1: 3}).iloc[0]
    assert ok["complete"] == 3 and ok["missing"] == ""
    assert _seed_list([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"


def test_superseded_table_owes_only_the_alphas_it_began(tmp_path: Path) -> None:
    old, new = tmp_path / "old.csv", tmp_path / "new.csv"
    rows("picnn").to_csv(old, index=False)  # α 0.1 and 0.2, seeds 0-2, four methods
    rows("picnn").to_csv(new, index=False)
    tables = {"picnn": old, "picnn64": new}
    got = protocol(tables, {0.05: 5, 0.1: 3}).set_index(["set", "alpha"])
    # no rows at 0.05: nothing owed, the replacement named; at 0.1 it is held to the protocol
    assert got.loc[("picnn", 0.05), "required"] == 0
    assert got.loc[("picnn", 0.05), "missing"] == "superseded by picnn64"
    assert got.loc[("picnn", 0.1), "required"] == 3
    assert got.loc[("picnn", 0.1), "missing"].startswith("eto_online: 0-2")
    # the replacement itself owes every α
    assert got.loc[("picnn64", 0.05), "required"] == 5
    # without its replacement among the tables, the old table owes everything again
    alone = protocol({"picnn": old}, {0.05: 5}).iloc[0]
    assert alone["required"] == 5 and alone["missing"].startswith("oracle: 0-4")
    md = protocol_markdown(got.reset_index())
    assert "| picnn | 0.05 | 0 | 0 (not owed) | superseded by picnn64 |" in md


def _paired_csv(path: Path, method: str, baseline: str, rows_: list[tuple[float, float, int]]
                ) -> None:
    pd.DataFrame([{"set": "box_add", "alpha": a, "method": method, "baseline": baseline,
                   "mean_diff": d, "ci_lo": d - 0.5, "ci_hi": d + 0.5, "t_lo": d - 0.4,
                   "t_hi": d + 0.4, "better": 0.5, "members": 438, "seeds": n}
                  for a, d, n in rows_]).to_csv(path, index=False)


def test_statement_reads_the_paired_intervals_and_judges_coverage(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    rows("box_add").to_csv(csv, index=False)
    online_rows("box_add").to_csv(tmp_path / "t_online.csv", index=False)
    _paired_csv(tmp_path / "t_paired_vs_eto.csv", "e2e", "eto", [(0.1, -3.0, 3), (0.2, -2.0, 3)])
    _paired_csv(tmp_path / "t_paired_vs_nominal.csv", "e2e", "nominal", [(0.1, 1.5, 3)])
    _paired_csv(tmp_path / "t_online_paired.csv", "e2e_online", "nominal", [(0.1, 0.7, 3)])
    got = statement({"box_add": csv})
    a1 = got[got.alpha == 0.1].iloc[0]
    assert a1.seeds == 3 and a1.target == pytest.approx(0.9)
    assert (a1.vs_eto, a1.vs_eto_lo, a1.vs_eto_hi) == (-3.0, -3.5, -2.5)
    assert a1.vs_nominal == 1.5 and a1.online_vs_nominal == 0.7
    # split: mean 0.91 >= 0.9 - 0.02 holds; online: mean 0.88, so it holds at tol 0.03, not 0.01
    assert a1.coverage_split == pytest.approx(0.91) and a1.holds_split
    assert a1.coverage_online == pytest.approx(0.88)
    assert a1.coverage_eto_split == pytest.approx(0.91)
    assert statement({"box_add": csv}, tol=0.03).iloc[0].holds_online
    assert not statement({"box_add": csv}, tol=0.01).iloc[0].holds_online
    a2 = got[got.alpha == 0.2].iloc[0]
    assert a2.vs_eto == -2.0 and np.isnan(a2.vs_nominal) and np.isnan(a2.coverage_online)
    md = statement_markdown(got)
    assert "| box_add | 0.1 | 3 | -3.00 [-3.50, -2.50] | +1.50 [+1.00, +2.00] |" in md
    assert "0.910 (holds)" in md


def test_statement_refuses_a_stale_paired_file(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    rows("box_add").to_csv(csv, index=False)
    _paired_csv(tmp_path / "t_paired_vs_nominal.csv", "e2e", "nominal", [(0.1, 1.5, 2)])
    with pytest.raises(SystemExit, match="2 seeds, the table 3"):
        statement({"box_add": csv})


def test_a_label_reads_its_set_and_online_rows_from_the_benchmark_itself(tmp_path: Path) -> None:
    """``picnn64`` (SET_OF) is a second table of set ``picnn``; with no ``_online_paired.csv``
    the online row comes from the benchmark's own ``e2e_online`` paired rows."""
    csv = tmp_path / "p.csv"
    pd.concat([rows("picnn"), online_rows("picnn")]).to_csv(csv, index=False)
    _paired_csv(tmp_path / "p_paired_vs_nominal.csv", "e2e", "nominal", [(0.1, -0.3, 3)])
    extra = pd.read_csv(tmp_path / "p_paired_vs_nominal.csv").assign(method="e2e_online",
                                                                     mean_diff=-0.2)
    pd.concat([pd.read_csv(tmp_path / "p_paired_vs_nominal.csv"), extra]).to_csv(
        tmp_path / "p_paired_vs_nominal.csv", index=False)
    got = statement({"picnn64": csv}).set_index("alpha")
    assert got.loc[0.1, "set"] == "picnn64"
    assert got.loc[0.1, "vs_nominal"] == -0.3 and got.loc[0.1, "online_vs_nominal"] == -0.2
    assert got.loc[0.1, "coverage_online"] == pytest.approx(0.88)
    assert len(load_set("picnn64", csv)) == len(rows("picnn")) + 3
    box = tmp_path / "b.csv"
    rows("box_add").to_csv(box, index=False)
    with pytest.raises(SystemExit, match="no finished rows of set 'picnn'"):
        load_set("picnn64", box)
