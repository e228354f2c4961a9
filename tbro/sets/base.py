"""The uncertainty-set interface: a set knows its cvxpy parameters and its support function."""

from __future__ import annotations

import abc
from collections.abc import Sequence

import cvxpy as cp
import numpy as np
import torch


class UncertaintySet(abc.ABC):
    """A convex set Ω ⊂ R^n whose shape is given by cvxpy parameters.

    The robust-counterpart builder replaces every occurrence ``zᵀu`` (u ∈ Ω) by the support
    function ``h_Ω(z) = max_{u∈Ω} zᵀu``, written with auxiliary variables and constraints that
    are DPP in the set's parameters, so the result can become a differentiable layer.
    """

    def __init__(self, n: int) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = int(n)

    @property
    @abc.abstractmethod
    def parameters(self) -> list[cp.Parameter]:
        """The set's cvxpy parameters, in the order a layer expects their tensors."""

    @abc.abstractmethod
    def support(self, z: cp.Expression) -> tuple[cp.Expression, list[cp.Constraint]]:
        """Return ``(expr, constraints)`` with ``min over aux vars of expr == max_{u∈Ω} zᵀu``."""

    @abc.abstractmethod
    def contains(self, u: np.ndarray, *values: np.ndarray, tol: float = 1e-6) -> bool:
        """Numerically test ``u ∈ Ω`` for the given parameter values."""

    def primal_max(self, z: np.ndarray, *values: np.ndarray) -> tuple[float, np.ndarray]:
        """Solve ``max_{u∈Ω} zᵀu`` directly (the primal side; used for primal = dual checks)."""
        u = cp.Variable(self.n)
        cons = self.primal_constraints(u, *values)
        prob = cp.Problem(cp.Maximize(np.asarray(z, dtype=float) @ u), cons)
        prob.solve(solver=cp.CLARABEL)
        if prob.status not in ("optimal", "optimal_inaccurate"):
            raise RuntimeError(f"inner maximisation over {type(self).__name__} ended {prob.status}")
        return float(prob.value), np.asarray(u.value)

    @abc.abstractmethod
    def primal_constraints(self, u: cp.Variable, *values: np.ndarray) -> list[cp.Constraint]:
        """Constraints describing ``u ∈ Ω`` for fixed numeric parameter values."""

    def _check_values(self, values: Sequence[np.ndarray]) -> list[np.ndarray]:
        params = self.parameters
        if len(values) != len(params):
            raise ValueError(f"{type(self).__name__} expects {len(params)} parameter values "
                             f"({', '.join(p.name() for p in params)}), got {len(values)}")
        out = []
        for p, v in zip(params, values, strict=True):
            a = np.asarray(v, dtype=float)
            if a.shape != p.shape:
                raise ValueError(f"{p.name()} must have shape {p.shape}, got {a.shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"{p.name()} contains NaN or inf values")
            out.append(a)
        return out

    @abc.abstractmethod
    def image(self, shift: np.ndarray | None = None,
              scale: np.ndarray | None = None) -> UncertaintySet:
        """A fresh set of the same family for the image ``{shift + scale ⊙ u : u ∈ Ω}``.

        Without a map (both ``None``) this is a fresh copy with new cvxpy parameters.
        """

    @abc.abstractmethod
    def image_params(self, params: Sequence[torch.Tensor], shift: torch.Tensor,
                     scale: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Batched parameters of the image set under ``y = shift + scale ⊙ u`` (exact, differentiable)."""

    def with_bounds(self, lower: np.ndarray | float | None,
                    upper: np.ndarray | float | None) -> UncertaintySet:
        """The set intersected with known data bounds where the family needs them to be compact.

        Box and ellipsoid sets are bounded as predicted and are returned unchanged; polyhedral
        (PICNN) sets add the bounds (see :class:`tbro.PICNNSet`).
        """
        return self

    def signature(self) -> tuple:
        """A hashable description of the set's structure: equal signatures share one layer."""
        return (type(self).__name__, self.n)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={self.n})"
