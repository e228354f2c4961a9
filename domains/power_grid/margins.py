"""LinDistFlow's error against OpenDSS per bus-phase, measured over the data: the LP's margins.

The lossless linear model errs by different amounts at different rows (up to about 0.02 p.u. low
on the high side at some rows, where OpenDSS is higher), so one margin for all rows is either
unsafe at some rows or a permanent false violation at others. :func:`measure_margins` re-solves
sampled days of the PJM data (idle, random charging and random discharging batteries) in both
models and returns, per row, the largest amount by which OpenDSS exceeds LinDistFlow where the
voltage is high (``hi``) and falls short of it where the voltage is low (``lo``), plus a buffer.

``python -m tbro_domains.power_grid.margins`` writes ``feeders/ieee13_margins.json`` (committed;
the domain's default margins); ``tests/domains/power_grid/test_margins.py`` checks on other days
that the stored margins cover the error.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

MARGINS_FILE = Path(__file__).parent / "feeders" / "ieee13_margins.json"


def sample_errors(domain, days: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per (sample, hour, row): ``(OpenDSS − LinDistFlow, |V| OpenDSS)`` for the data days
    ``days`` (indices into ``domain.daily``) with idle, randomly charging and randomly
    discharging batteries."""
    m, rng = domain.model, np.random.default_rng(seed)
    pm = m.p_max
    err, volt = [], []
    for i in days:
        y = domain.daily.Y[i]
        for mode in ("idle", "charge", "discharge"):
            pc, pdis = np.zeros((m.n_batteries, m.T)), np.zeros((m.n_batteries, m.T))
            if mode == "charge":
                pc = pm[:, None] * rng.uniform(0, 1, (m.n_batteries, m.T))
            elif mode == "discharge":
                pdis = pm[:, None] * rng.uniform(0, 1, (m.n_batteries, m.T))
            v, _ = domain.nonlinear_voltages(y, pc, pdis)
            lin = m.voltages_sq(torch.as_tensor(y), torch.as_tensor(pc),
                                torch.as_tensor(pdis)).clamp_min(0).sqrt().numpy()
            err.append(v - lin)
            volt.append(v)
    return np.stack(err), np.stack(volt)


def measure_margins(domain, days: np.ndarray, buffer: float = 0.001, seed: int = 0,
                    high: float = 1.03, low: float = 0.99) -> dict:
    """Per-row margins from :func:`sample_errors`: ``hi[r]`` = max of OpenDSS − LinDistFlow over
    hours where OpenDSS is above ``high``, ``lo[r]`` = max of LinDistFlow − OpenDSS where it is
    below ``low`` (0 where never so), each plus ``buffer``."""
    err, volt = sample_errors(domain, days, seed)
    e, v = err.reshape(-1, err.shape[-1]), volt.reshape(-1, volt.shape[-1])
    hi = np.where(v > high, e, -np.inf).max(0)
    lo = np.where(v < low, -e, -np.inf).max(0)
    hi = np.clip(np.where(np.isfinite(hi), hi, 0.0), 0, None) + buffer
    lo = np.clip(np.where(np.isfinite(lo), lo, 0.0), 0, None) + buffer
    return {"rows": [list(r) for r in domain.network.rows], "hi": hi.round(5).tolist(),
            "lo": lo.round(5).tolist(), "buffer": buffer, "high": high, "low": low,
            "days": int(len(days)), "first_day": str(domain.daily.dates[days[0]]),
            "last_day": str(domain.daily.dates[days[-1]]), "samples_per_day": 3,
            "max_error_hi": float(np.where(v > high, e, -np.inf).max()),
            "max_error_lo": float(np.where(v < low, -e, -np.inf).max())}


def load_margins(path: Path = MARGINS_FILE) -> tuple[np.ndarray, np.ndarray]:
    """``(hi, lo)`` per row from the committed margins file."""
    d = json.loads(Path(path).read_text())
    return np.asarray(d["hi"], float), np.asarray(d["lo"], float)


if __name__ == "__main__":  # every 3rd day of the PJM file (even days are left for the test)
    from tbro.io import atomic_write_text
    from tbro_domains.power_grid.domain import PowerGridDomain

    dom = PowerGridDomain(PowerGridDomain.Config(margins="none"))
    out = measure_margins(dom, np.arange(1, dom.daily.n_days, 3))
    atomic_write_text(MARGINS_FILE, json.dumps(out, indent=1) + "\n")
    print(f"wrote {MARGINS_FILE}: max hi {max(out['hi']):.4f}, max lo {max(out['lo']):.4f}")
