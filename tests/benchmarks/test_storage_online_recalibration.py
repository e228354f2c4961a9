"""benchmarks/storage_online_recalibration.py: online recalibration of trained models equals the
runner's ``eto_online`` evaluation on the same model, writes rows and per-day losses that agree,
and refuses other code and non-E2E methods."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from storage_online_recalibration import load_domain, main, recalibrate  # noqa: E402

from tbro.experiment import Cell  # noqa: E402
from tbro.report import loss_file  # noqa: E402
from tbro_domains.storage.domain import StorageDomain  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / ".." / "shared" / "data" / "pjm" / "storage_data.csv"
pytestmark = pytest.mark.skipif(
    not DATA.is_file(),
    reason=f"PJM data not found at {DATA.resolve()} (shared/data/pjm/storage_data.csv)")
SMALL = {"n_train": 300, "n_val": 60, "n_cal": 100, "test_frac": 0.05, "epochs": 10,
         "bound_check_days": 10, "data_path": str(DATA), "sets": ["box_add"],
         "methods": ["eto", "eto_online", "e2e"], "e2e_epochs": 2}


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny benchmark: ``bench.csv`` with its run folder ``bench_run`` beside it."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("online")
    run_dir = root / "bench_run"
    StorageDomain.from_preset("quick", SMALL).run(run_dir, progress=False)
    shutil.copy(run_dir / "results.csv", root / "bench.csv")
    return root / "bench.csv"


def test_recalibrating_the_eto_model_reproduces_the_runners_eto_online_row(bench: Path,
                                                                          tmp_path: Path):
    run_dir = tmp_path / "bench_run"
    shutil.copytree(bench.with_name("bench_run"), run_dir)
    rows = pd.read_csv(bench)
    runner = rows[rows["method"] == "eto_online"].iloc[0]
    row = recalibrate(load_domain(run_dir), run_dir, Cell(0, "box_add", "eto", 0.1))
    assert row["method"] == "eto_online"
    assert row["task_loss"] == pytest.approx(runner["task_loss"], abs=1e-9)
    assert row["coverage"] == pytest.approx(runner["coverage"], abs=1e-12)
    assert row["q"] == pytest.approx(runner["q"], abs=1e-9)


def test_e2e_online_rows_and_losses(bench: Path):
    assert main(["--csv", str(bench)]) == 0
    out = pd.read_csv(bench.with_name("bench_online.csv"))
    assert list(out["method"]) == ["e2e_online"]
    r = out.iloc[0]
    split = pd.read_csv(bench).set_index("method").loc["e2e"]
    assert r["code_hash"] == split["code_hash"] and r["source_commit"] == split["commit"]
    losses = pd.read_csv(loss_file(bench.with_name("bench_run"), "e2e_online", "box_add", 0.1, 0))
    assert np.nanmean(losses["loss"]) == pytest.approx(r["task_loss"], rel=1e-9)
    assert 0.0 <= r["coverage"] <= 1.0 and r["n"] == len(losses)
    paired = pd.read_csv(bench.with_name("bench_online_paired.csv"))
    assert set(paired["baseline"]) == {"e2e", "eto_online"}
    assert bench.with_name("bench_online_coverage_vs_alpha.png").stat().st_size > 0
    # a rerun skips the finished cell
    assert main(["--csv", str(bench)]) == 0
    assert len(pd.read_csv(bench.with_name("bench_online.csv"))) == 1


def test_refuses_other_code_and_baseline_methods(bench: Path, tmp_path: Path):
    rows = pd.read_csv(bench)
    rows["code_hash"] = "000000000000"
    other = tmp_path / "other.csv"
    rows.to_csv(other, index=False)
    shutil.copytree(bench.with_name("bench_run"), tmp_path / "other_run")
    with pytest.raises(SystemExit, match="code_hash"):
        main(["--csv", str(other)])
    with pytest.raises(SystemExit, match="--method"):
        main(["--csv", str(bench), "--method", "eto"])
    with pytest.raises(SystemExit, match="not found"):
        main(["--csv", str(tmp_path / "absent.csv")])
