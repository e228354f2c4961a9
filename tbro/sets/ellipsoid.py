"""Ellipsoid ``{μ + L w : ‖w‖₂ ≤ 1}`` with support function ``μᵀz + ‖Lᵀz‖₂``."""

from __future__ import annotations

from collections.abc import Sequence

import cvxpy as cp
import numpy as np
import torch

from tbro.sets.base import UncertaintySet


class EllipsoidSet(UncertaintySet):
    """Ellipsoid given by its centre ``mean`` and shape matrix ``L`` (e.g. √q · Cholesky factor).

    Note the transpose: ``max_{‖w‖≤1} zᵀ(μ + Lw) = μᵀz + ‖Lᵀz‖₂`` (e2e-conformal once used ‖Lz‖).
    """

    def __init__(self, n: int, name: str = "ellipsoid") -> None:
        super().__init__(n)
        self.mean = cp.Parameter(self.n, name=f"{name}_mean")
        self.shape = cp.Parameter((self.n, self.n), name=f"{name}_L")

    @property
    def parameters(self) -> list[cp.Parameter]:
        return [self.mean, self.shape]

    def support(self, z: cp.Expression) -> tuple[cp.Expression, list[cp.Constraint]]:
        return self.mean @ z + cp.norm(self.shape.T @ z, 2), []

    def primal_constraints(self, u: cp.Variable, *values: np.ndarray) -> list[cp.Constraint]:
        mu, L = self._check_values(values)
        w = cp.Variable(self.n)
        return [u == mu + L @ w, cp.norm(w, 2) <= 1]

    def contains(self, u: np.ndarray, *values: np.ndarray, tol: float = 1e-6) -> bool:
        mu, L = self._check_values(values)
        w, *_ = np.linalg.lstsq(L, np.asarray(u, dtype=float) - mu, rcond=None)
        resid = np.linalg.norm(L @ w - (np.asarray(u, dtype=float) - mu))
        return bool(np.linalg.norm(w) <= 1 + tol and resid <= tol * max(1.0, np.abs(L).max()))

    def image(self, shift: np.ndarray | None = None,
              scale: np.ndarray | None = None) -> EllipsoidSet:
        return EllipsoidSet(self.n)

    def image_params(self, params: Sequence[torch.Tensor], shift: torch.Tensor,
                     scale: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(μ, L) -> (shift + scale ⊙ μ, diag(scale) L)``."""
        m, L = params
        return shift + scale * m, scale.unsqueeze(-1) * L
