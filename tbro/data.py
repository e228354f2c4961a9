"""Feature scaling shared by domains (statistics from the training split only, no leakage) and
the affine map from a predictor's units to a problem's units."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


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


@dataclass(frozen=True)
class AffineMap:
    """Per-coordinate map ``y = shift + scale ⊙ u`` from a predictor's units to the problem's.

    A domain whose predictor works in standardised units ``u`` and whose robust problem is in
    physical units ``y`` puts one of these on its :class:`tbro.DataSplits` (``target_map``);
    the core then maps every predicted set exactly (the image of the set is the set of the
    images) before it reaches the robust layer, and maps true targets for the task loss.
    """

    shift: torch.Tensor
    scale: torch.Tensor

    def __post_init__(self) -> None:
        shift = torch.as_tensor(self.shift, dtype=torch.float64)
        scale = torch.as_tensor(self.scale, dtype=torch.float64)
        if shift.ndim != 1 or scale.shape != shift.shape:
            raise ValueError(f"shift and scale must be 1-D of equal length, got shapes "
                             f"{tuple(shift.shape)} and {tuple(scale.shape)}")
        if not (torch.isfinite(shift).all() and torch.isfinite(scale).all()):
            raise ValueError("shift and scale must be finite")
        if not bool((scale > 0).all()):
            raise ValueError("scale must be positive")
        object.__setattr__(self, "shift", shift)
        object.__setattr__(self, "scale", scale)

    @classmethod
    def from_standardizer(cls, s: Standardizer) -> AffineMap:
        """The inverse of a fitted :class:`Standardizer` (standardised -> original units)."""
        return cls(torch.as_tensor(np.asarray(s.mean, float)), torch.as_tensor(np.asarray(s.std, float)))

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """``shift + scale ⊙ u`` in ``u``'s dtype."""
        return self.shift.to(u.dtype) + self.scale.to(u.dtype) * u
