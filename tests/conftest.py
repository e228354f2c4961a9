"""Shared test setup: single-threaded torch (CI has 2 cores) and float64 helpers."""

import pathlib
import sys

import pytest
import torch

torch.set_num_threads(1)
ROOT = pathlib.Path(__file__).resolve().parents[1]
for _p in (ROOT / "examples", ROOT / "tests"):  # the example domain; tests/reference_results.py
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(0)
