"""Feature scaling shared by domains: statistics from the training split only (no leakage)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Standardizer:
    """Per-feature affine map ``z = (a − mean) / std`` over the last axis.

    Fit it on training data only and apply it to every split. The std of a constant feature is
    taken as 1, so such a feature maps to 0 instead of NaN.
    """

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, a: np.ndarray) -> Standardizer:
        a = np.asarray(a, dtype=np.float64)
        if a.ndim < 2:
            raise ValueError(f"a: need an array of shape (..., features), got shape {a.shape}")
        flat = a.reshape(-1, a.shape[-1])
        if flat.shape[0] < 2:
            raise ValueError(f"a: need at least 2 rows to fit, got shape {a.shape}")
        if not np.isfinite(flat).all():
            raise ValueError("a: contains NaN or inf")
        std = flat.std(axis=0)
        return cls(mean=flat.mean(axis=0), std=np.where(std > 1e-12, std, 1.0))

    @property
    def scale(self) -> np.ndarray:
        return self.std

    def transform(self, a: np.ndarray) -> np.ndarray:
        return (np.asarray(a, dtype=np.float64) - self.mean) / self.std

    __call__ = transform

    def inverse(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z, dtype=np.float64) * self.std + self.mean
