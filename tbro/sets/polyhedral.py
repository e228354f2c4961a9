"""Lifted polyhedral set ``{u : ∃s, A[u; s] ≤ b}`` (e.g. a PICNN sublevel set), optionally
intersected with bounds ``lower ≤ u ≤ upper`` or the probability simplex."""

from __future__ import annotations

from collections.abc import Sequence

import cvxpy as cp
import numpy as np
import torch

from tbro.sets.base import UncertaintySet


class PICNNSet(UncertaintySet):
    """Projection onto u of the polyhedron ``A [u; s] ≤ b`` with ``n_aux`` auxiliary coordinates.

    With ``A, b`` from :meth:`tbro.PICNN.lift` this is exactly ``{u : g(x, u) ≤ q}``. The support
    function is the LP dual ``min_{ξ≥0} bᵀξ (+ bound / simplex multipliers)`` subject to
    ``A_uᵀξ (+ …) = z`` and ``A_sᵀξ = 0`` — strong duality holds whenever the set is non-empty.

    An unbounded set makes the robust problem unbounded, so the set must be compact: give both
    ``lower`` and ``upper``, or ``simplex=True``, or pass ``compact=True`` to state that the lift
    comes from a PICNN whose sublevel sets are bounded by construction
    (:attr:`tbro.PICNN.compact_sublevel_sets`: ``eps > 0`` and ``y_in_output=False``; with
    ``y_in_output=True`` the ε-term does not bound the set). Anything else is an error.
    """

    def __init__(self, n: int, n_rows: int, n_aux: int, lower: np.ndarray | float | None = None,
                 upper: np.ndarray | float | None = None, simplex: bool = False,
                 name: str = "picnn", compact: bool = False) -> None:
        super().__init__(n)
        if not (simplex or compact or (lower is not None and upper is not None)):
            raise ValueError("PICNNSet can be unbounded: give both lower and upper, simplex=True, "
                             "or compact=True for the lift of a PICNN with compact sublevel sets "
                             "(eps > 0 and y_in_output=False)")
        if n_rows < 1:
            raise ValueError(f"n_rows must be >= 1, got {n_rows}")
        if n_aux < 0:
            raise ValueError(f"n_aux must be >= 0, got {n_aux}")
        self.n_rows, self.n_aux = int(n_rows), int(n_aux)
        self.lower = None if lower is None else np.broadcast_to(np.asarray(lower, float), (n,)).copy()
        self.upper = None if upper is None else np.broadcast_to(np.asarray(upper, float), (n,)).copy()
        if self.lower is not None and self.upper is not None and (self.lower > self.upper).any():
            raise ValueError("lower must not exceed upper")
        self.simplex = bool(simplex)
        self.compact = bool(compact)
        self.A = cp.Parameter((self.n_rows, self.n + self.n_aux), name=f"{name}_A")
        self.b = cp.Parameter(self.n_rows, name=f"{name}_b")

    @property
    def parameters(self) -> list[cp.Parameter]:
        return [self.A, self.b]

    def support(self, z: cp.Expression) -> tuple[cp.Expression, list[cp.Constraint]]:
        xi = cp.Variable(self.n_rows, nonneg=True, name="picnn_dual")
        value = self.b @ xi
        lhs = self.A[:, : self.n].T @ xi
        cons: list[cp.Constraint] = []
        if self.n_aux:
            cons.append(self.A[:, self.n:].T @ xi == 0)
        if self.upper is not None:
            a = cp.Variable(self.n, nonneg=True, name="upper_dual")
            value, lhs = value + self.upper @ a, lhs + a
        if self.lower is not None:
            b = cp.Variable(self.n, nonneg=True, name="lower_dual")
            value, lhs = value - self.lower @ b, lhs - b
        if self.simplex:
            nu = cp.Variable(name="simplex_dual")
            eta = cp.Variable(self.n, nonneg=True, name="nonneg_dual")
            value, lhs = value + nu, lhs + nu - eta
        cons.append(lhs == z)
        return value, cons

    def primal_constraints(self, u: cp.Variable, *values: np.ndarray) -> list[cp.Constraint]:
        A, b = self._check_values(values)
        cons: list[cp.Constraint] = []
        if self.n_aux:
            s = cp.Variable(self.n_aux)
            cons.append(A[:, : self.n] @ u + A[:, self.n:] @ s <= b)
        else:
            cons.append(A @ u <= b)
        if self.upper is not None:
            cons.append(u <= self.upper)
        if self.lower is not None:
            cons.append(u >= self.lower)
        if self.simplex:
            cons += [u >= 0, cp.sum(u) == 1]
        return cons

    def contains(self, u: np.ndarray, *values: np.ndarray, tol: float = 1e-6) -> bool:
        """Feasibility LP in the auxiliary coordinates (exact membership test)."""
        A, b = self._check_values(values)
        u = np.asarray(u, dtype=float)
        if self.upper is not None and (u > self.upper + tol).any():
            return False
        if self.lower is not None and (u < self.lower - tol).any():
            return False
        if self.simplex and ((u < -tol).any() or abs(u.sum() - 1) > tol * self.n):
            return False
        if not self.n_aux:
            return bool(np.all(A @ u <= b + tol))
        s = cp.Variable(self.n_aux)
        slack = cp.Variable()
        prob = cp.Problem(cp.Minimize(slack), [A[:, self.n:] @ s - slack <= b - A[:, : self.n] @ u])
        prob.solve(solver=cp.CLARABEL)
        return bool(prob.status in ("optimal", "optimal_inaccurate") and prob.value <= tol)

    def _like(self, lower: np.ndarray | None, upper: np.ndarray | None) -> PICNNSet:
        return PICNNSet(self.n, self.n_rows, self.n_aux, lower=lower, upper=upper,
                        simplex=self.simplex, compact=self.compact)

    def image(self, shift: np.ndarray | None = None,
              scale: np.ndarray | None = None) -> PICNNSet:
        """The image set; bounds map with the data (``lower' = shift + scale ⊙ lower``)."""
        if shift is None and scale is None:
            return self._like(self.lower, self.upper)
        if self.simplex:
            raise ValueError("a simplex-constrained PICNNSet has no affine image of the same "
                             "family; map the data before building the set instead")
        shift = np.broadcast_to(np.asarray(0.0 if shift is None else shift, float), (self.n,))
        scale = np.broadcast_to(np.asarray(1.0 if scale is None else scale, float), (self.n,))
        lo = None if self.lower is None else shift + scale * self.lower
        up = None if self.upper is None else shift + scale * self.upper
        return self._like(lo, up)

    def image_params(self, params: Sequence[torch.Tensor], shift: torch.Tensor,
                     scale: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``A_u u + A_s s ≤ b  ->  (A_u / scale) y + A_s s ≤ b + A_u (shift / scale)``."""
        A, b = params
        A_u = A[..., : self.n]
        A_new = torch.cat([A_u / scale, A[..., self.n:]], dim=-1)
        b_new = b + torch.einsum("...mn,n->...m", A_u, shift / scale)
        return A_new, b_new

    def with_bounds(self, lower: np.ndarray | float | None,
                    upper: np.ndarray | float | None) -> PICNNSet:
        """Intersect with ``lower ≤ u ≤ upper`` (the tighter of these and the set's own bounds)."""
        def tighter(own, new, pick):
            if new is None:
                return own
            new = np.broadcast_to(np.asarray(new, float), (self.n,)).copy()
            return new if own is None else pick(own, new)

        return self._like(tighter(self.lower, lower, np.maximum),
                          tighter(self.upper, upper, np.minimum))

    def signature(self) -> tuple:
        def key(a):
            return None if a is None else tuple(float(v) for v in a)

        return (type(self).__name__, self.n, self.n_rows, self.n_aux, key(self.lower),
                key(self.upper), self.simplex, self.compact)


PolyhedralSet = PICNNSet
