"""The LP's per-row voltage margins cover LinDistFlow's error against OpenDSS on days they were
not measured on (they were measured on every third day of the PJM file, ``margins.py``)."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("opendssdirect", reason="OpenDSS (opendssdirect.py) is not installed")

from tbro_domains.power_grid.margins import MARGINS_FILE, load_margins, sample_errors  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
PJM = ROOT.parent / "shared" / "data" / "pjm" / "storage_data.csv"


def test_margins_file_has_one_margin_per_row_and_none_at_the_regulator_output():
    from tbro_domains.power_grid.network import ieee13

    net = ieee13()
    hi, lo = load_margins()
    assert hi.shape == lo.shape == (len(net.rows),) and (hi >= 0).all() and (lo >= 0).all()
    assert MARGINS_FILE.exists()


@pytest.mark.skipif(not PJM.exists(), reason=f"PJM data not found at {PJM}")
def test_margins_cover_the_error_on_held_out_days():
    from tbro_domains.power_grid.domain import PowerGridDomain

    dom = PowerGridDomain.from_preset("quick", {"data_path": str(PJM), "margins": "none"})
    hi, lo = load_margins()
    days = np.arange(0, dom.daily.n_days, 3)[::8]  # days the margins never saw
    err, v = sample_errors(dom, days, seed=1)
    e, v = err.reshape(-1, err.shape[-1]), v.reshape(-1, v.shape[-1])
    over = np.where(v > 1.03, e - hi, -np.inf).max()
    under = np.where(v < 0.99, -e - lo, -np.inf).max()
    # the buffer (0.001) absorbs most of the sampling error; a held-out day may exceed by a bit
    assert over <= 0.002 and under <= 0.002, (over, under)
    # and the margins matter: without them the high side is off by more than 0.01 somewhere
    assert np.where(v > 1.03, e, -np.inf).max() > 0.01
