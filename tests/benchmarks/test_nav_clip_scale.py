"""benchmarks/nav_clip_scale.py: the clip factor is min(1, c / g), windows average the right
updates, per-agent means are the means of the seeds' window means, bad input is refused."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from nav_clip_scale import cell_windows, clip_scale, main  # noqa: E402


def test_clip_scale_is_the_factor_clip_grad_norm_applies():
    import torch

    for g_target in (0.1, 0.5, 2.0, 7.3):
        p = torch.nn.Parameter(torch.zeros(3))
        p.grad = torch.tensor([g_target, 0.0, 0.0])
        before = p.grad.clone()
        g = float(torch.nn.utils.clip_grad_norm_([p], 0.5))
        ratio = float(p.grad.norm() / before.norm())
        assert clip_scale(np.array([g]), 0.5)[0] == pytest.approx(ratio, rel=1e-5)
    assert clip_scale(np.array([0.0]), 0.5)[0] == 1.0
    with pytest.raises(ValueError, match="max_norm"):
        clip_scale(np.array([1.0]), 0.0)


def test_windows_average_their_own_updates():
    curve = pd.DataFrame({"frames": [50_000, 100_000, 200_000, 600_000],
                          "grad_norm": [0.25, 1.0, 2.0, 5.0],
                          "ep_success": [0.0, np.nan, 0.5, 1.0]})
    w = {r["hi"]: r for r in cell_windows(curve, 0.5)}
    assert w[100_000]["updates"] == 2 and w[100_000]["scale"] == pytest.approx((1 + 0.5) / 2)
    assert w[100_000]["grad_norm"] == pytest.approx(0.625)
    assert w[100_000]["train_success"] == pytest.approx(0.0)  # NaN updates are skipped
    assert w[500_000]["scale"] == pytest.approx(0.25)
    assert w[1_000_000]["scale"] == pytest.approx(0.1)
    assert 2_000_000 not in w  # no updates there: no row
    with pytest.raises(ValueError, match="grad_norm"):
        cell_windows(curve.drop(columns="grad_norm"), 0.5)


def test_main_writes_per_seed_rows_and_the_mean_over_seeds(tmp_path: Path):
    run = tmp_path / "run"
    for seed, g in ((0, 1.0), (1, 0.25)):
        d = run / f"oracleegomap_aux_smon_seed{seed}"
        d.mkdir(parents=True)
        pd.DataFrame({"frames": [50_000], "grad_norm": [g], "ep_success": [0.0]}).to_csv(
            d / "learning_curve.csv", index=False)
    out = tmp_path / "clip"
    assert main(["--run", str(run), "--out", str(out)]) == 0
    rows = pd.read_csv(out.with_suffix(".csv"))
    assert sorted(rows["seed"]) == [0, 1] and set(rows["agent"]) == {"oracleegomap_aux"}
    md = out.with_suffix(".md").read_text()
    assert "| smon | oracleegomap_aux | (0M, 0.1M] | 2 | 0.750 | 0.62 | 0.000 |" in md
    # a pilot's folders are <arm>_seed<S>, without a task
    d = tmp_path / "pilot" / "oracleegomap_aux_sepclip_seed2"
    d.mkdir(parents=True)
    pd.DataFrame({"frames": [50_000], "grad_norm": [2.0]}).to_csv(d / "learning_curve.csv",
                                                                  index=False)
    assert main(["--run", str(tmp_path / "pilot"), "--out", str(out)]) == 0
    row = pd.read_csv(out.with_suffix(".csv")).iloc[0]
    assert (row["agent"], row["seed"], row["scale"]) == ("oracleegomap_aux_sepclip", 2, 0.25)
    with pytest.raises(SystemExit, match="no learning_curve"):
        main(["--run", str(tmp_path / "out_empty_dir_missing"), "--out", str(out)])
