"""Optimality certificates of a returned solve: primal and dual residuals and the duality gap.

A solver's "optimal" status is not trusted: every backend hands its iterate ``(x, z, s)`` of

    minimise ½ xᵀPx + qᵀx   subject to   A x + s = b,  s ∈ K        (dual: z ∈ K*)

to :func:`check_solution`, which measures, each relative to the size of the terms involved,

- primal residual  ``dist(b − A x, K) / (1 + max(‖A x‖∞, ‖b‖∞))``,
- dual residual    ``‖P x + q + Aᵀ z‖∞ / (1 + max(‖P x‖∞, ‖q‖∞, ‖Aᵀ z‖∞))`` and
  ``dist(z, K*) / (1 + ‖z‖∞)``,
- duality gap      ``|pobj − dobj| / (1 + max(|pobj|, |dobj|))`` with
  ``pobj = ½xᵀPx + qᵀx``, ``dobj = −½xᵀPx − bᵀz``,

and reports the first one above ``tol``. The cones here are self-dual (zero's dual is free).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tbro.layers.canonical import ConeDims

DEFAULT_RESIDUAL_TOL = 1e-6


@dataclass(frozen=True)
class Residuals:
    """Scaled residuals of one solve (see the module docstring)."""

    primal: float
    dual: float
    dual_cone: float
    gap: float

    def failure(self, tol: float) -> str | None:
        """A reason string if some residual exceeds ``tol``, else None."""
        for name, val in (("primal residual", self.primal), ("dual residual", self.dual),
                          ("dual cone violation", self.dual_cone), ("duality gap", self.gap)):
            if not np.isfinite(val) or val > tol:
                return f"{name} {val:.2e} > tol {tol:.1e}"
        return None


def _soc_dist(v: np.ndarray) -> float:
    """Euclidean distance of ``v = (t, w)`` to the second-order cone ``‖w‖ ≤ t``."""
    t, nw = v[0], float(np.linalg.norm(v[1:]))
    if nw <= t:
        return 0.0
    if nw <= -t:
        return float(np.linalg.norm(v))
    return (nw - t) / np.sqrt(2.0)


def cone_distance(v: np.ndarray, dims: ConeDims, zero_is_origin: bool) -> float:
    """∞-norm-style distance of ``v`` to ``K`` (``zero_is_origin``) or to ``K*`` (zero block free)."""
    d = 0.0
    if dims.zero and zero_is_origin:
        d = max(d, float(np.abs(v[: dims.zero]).max()))
    i = dims.zero
    if dims.nonneg:
        d = max(d, float(np.maximum(-v[i : i + dims.nonneg], 0.0).max()))
    i += dims.nonneg
    for k in dims.soc:
        d = max(d, _soc_dist(v[i : i + k]))
        i += k
    return d


def residuals(p: sp.spmatrix, q: np.ndarray, a: sp.spmatrix, b: np.ndarray, dims: ConeDims,
              x: np.ndarray, z: np.ndarray) -> Residuals:
    """Scaled residuals of ``(x, z)`` for the solver-form problem (see the module docstring)."""
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
        nan = float("nan")
        return Residuals(nan, nan, nan, nan)
    ax = a @ x
    px = p @ x
    atz = a.T @ z
    inf = lambda v: float(np.abs(v).max()) if v.size else 0.0  # noqa: E731
    primal = cone_distance(b - ax, dims, zero_is_origin=True) / (1.0 + max(inf(ax), inf(b)))
    dual = inf(px + q + atz) / (1.0 + max(inf(px), inf(q), inf(atz)))
    dual_cone = cone_distance(z, dims, zero_is_origin=False) / (1.0 + inf(z))
    xpx = float(x @ px)
    pobj = 0.5 * xpx + float(q @ x)
    dobj = -0.5 * xpx - float(b @ z)
    gap = abs(pobj - dobj) / (1.0 + max(abs(pobj), abs(dobj)))
    return Residuals(primal, dual, dual_cone, gap)
