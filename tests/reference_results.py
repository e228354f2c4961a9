"""Reference results of the quick presets at commit a024563 (before the experiment-layer
refactor), and the check that a run reproduces them."""

from pathlib import Path

import pandas as pd

REFERENCE = Path(__file__).resolve().parent / "data" / "reference"
METRICS = ["mse", "task_loss", "coverage", "q", "failed", "coverage_lo", "coverage_hi", "n"]


def assert_matches_reference(results_csv: Path, name: str, rtol: float = 1e-7) -> None:
    """Every reference cell is in the run with the same numbers (runs may hold more cells, e.g.
    the nominal and oracle baselines added later); ``rtol`` only absorbs floating-point noise of
    another CPU."""
    ref = pd.read_csv(REFERENCE / name)
    got = pd.read_csv(results_csv)
    keys = ["seed", "set", "method", "alpha"]
    got = got.set_index(keys)
    ref = ref.set_index(keys)
    missing = [k for k in ref.index if k not in got.index]
    assert not missing, f"reference cells missing from the run: {missing}"
    pd.testing.assert_frame_equal(got.loc[ref.index, METRICS], ref[METRICS], check_exact=False,
                                  rtol=rtol, check_dtype=False)
