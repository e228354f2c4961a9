"""Box set ``{u : |u − c| ≤ ρ}`` with support function ``cᵀz + ρᵀ|z|``."""

from __future__ import annotations

from collections.abc import Sequence

import cvxpy as cp
import numpy as np
import torch

from tbro.sets.base import UncertaintySet


class BoxSet(UncertaintySet):
    """Axis-aligned box with centre ``center`` and non-negative half-widths ``radius``."""

    def __init__(self, n: int, name: str = "box") -> None:
        super().__init__(n)
        self.center = cp.Parameter(self.n, name=f"{name}_center")
        self.radius = cp.Parameter(self.n, nonneg=True, name=f"{name}_radius")

    @property
    def parameters(self) -> list[cp.Parameter]:
        return [self.center, self.radius]

    def support(self, z: cp.Expression) -> tuple[cp.Expression, list[cp.Constraint]]:
        if not z.variables() and not z.parameters():
            # a constant direction (uncertain data with a fixed coefficient, e.g. a load in a
            # voltage row): |z| is a number, so no auxiliary variables are needed
            return self.center @ z + self.radius @ np.abs(np.asarray(z.value, dtype=float)), []
        # ρᵀ|z| as ρᵀt with t ≥ ±z: exact because ρ ≥ 0 and the expression is minimised.
        t = cp.Variable(z.shape, name="box_abs")
        return self.center @ z + self.radius @ t, [t >= z, t >= -z]

    def primal_constraints(self, u: cp.Variable, *values: np.ndarray) -> list[cp.Constraint]:
        c, r = self._check_values(values)
        if (r < 0).any():
            raise ValueError("box_radius must be non-negative")
        return [u >= c - r, u <= c + r]

    def contains(self, u: np.ndarray, *values: np.ndarray, tol: float = 1e-6) -> bool:
        c, r = self._check_values(values)
        if (r < 0).any():
            raise ValueError("box_radius must be non-negative")
        return bool(np.all(np.abs(np.asarray(u, dtype=float) - c) <= r + tol))

    def image(self, shift: np.ndarray | None = None, scale: np.ndarray | None = None) -> BoxSet:
        return BoxSet(self.n)

    def image_params(self, params: Sequence[torch.Tensor], shift: torch.Tensor,
                     scale: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(c, r) -> (shift + scale ⊙ c, scale ⊙ r)``."""
        c, r = params
        return shift + scale * c, scale * r
