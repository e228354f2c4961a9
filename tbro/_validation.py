"""Small input checks shared by the core: every error names the offending argument."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch


def check_alpha(alpha: float, name: str = "alpha") -> float:
    """Return ``alpha`` as float if it is a miscoverage level in (0, 1)."""
    try:
        a = float(alpha)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number in (0, 1) (miscoverage = 1 - confidence_level), "
                        f"got {alpha!r}") from exc
    if not (0.0 < a < 1.0) or math.isnan(a):
        raise ValueError(f"{name} must lie in (0, 1) (miscoverage = 1 - confidence_level), got {alpha!r}")
    return a


def check_finite(x: torch.Tensor | np.ndarray, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` if ``x`` holds NaN or inf."""
    if isinstance(x, torch.Tensor):
        bad = not bool(torch.isfinite(x).all())
    else:
        bad = not bool(np.isfinite(np.asarray(x, dtype=float)).all())
    if bad:
        raise ValueError(f"{name} contains NaN or inf values")


def check_shape(x: torch.Tensor | np.ndarray, trailing: Sequence[int], name: str) -> None:
    """Check that the trailing dimensions of ``x`` equal ``trailing``."""
    shape = tuple(x.shape)
    trailing = tuple(int(t) for t in trailing)
    k = len(trailing)
    if len(shape) < k or shape[len(shape) - k:] != trailing:
        raise ValueError(f"{name} must have trailing shape {trailing}, got {shape}")
