"""Robust battery layers over box, ellipsoid and PICNN price sets, and the map to price units.

The predictors work in standardised price units ỹ = (y − μ) / s (μ, s per hour, from the training
split). The robust problem is parameterised in $/MWh, so the predicted set Ω̃ is mapped back by the
affine bijection y = μ + s ⊙ ỹ before it reaches the layer:

* box       (c̃, r̃)  ->  (μ + s ⊙ c̃,  s ⊙ r̃)
* ellipsoid (m̃, L̃)  ->  (μ + s ⊙ m̃,  diag(s) L̃)
* PICNN     A [ỹ; σ] ≤ b  ->  A_y diag(1/s) y + A_σ σ ≤ b + A_y (μ / s)

These maps are exact (the image of the set is the set of the images) and differentiable, so E2E
gradients flow through them. The PICNN set is additionally intersected with the physical price
bounds [lower, upper] ($/MWh) so that the robust problem stays bounded even when the learned
sublevel set is not (the compactness guard); ``bound_hits`` reports how often the worst case sits
on those bounds.
"""

from __future__ import annotations

from typing import Any

import cvxpy as cp
import numpy as np
import torch

import tbro
from domains.power_grid.storage.problem import BatteryParams, battery_problem

SET_KINDS = ("box", "ellipsoid", "picnn")


def check_set_kind(set_kind: str) -> str:
    """Return ``set_kind`` or raise naming the argument and the allowed values."""
    if set_kind not in SET_KINDS:
        raise ValueError(f"set_kind: must be one of {SET_KINDS}, got {set_kind!r}")
    return set_kind


def to_price_units(set_kind: str, params: tuple[torch.Tensor, ...], y_mean: torch.Tensor,
                   y_std: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Map batched set parameters from standardised to price units (see module docstring)."""
    check_set_kind(set_kind)
    mu, s = y_mean.to(params[0].dtype), y_std.to(params[0].dtype)
    if set_kind == "box":
        c, r = params
        return mu + s * c, s * r
    if set_kind == "ellipsoid":
        m, L = params
        return mu + s * m, s.unsqueeze(-1) * L
    A, b = params
    n = mu.shape[-1]
    A_y = A[..., :n]
    A_new = torch.cat([A_y / s, A[..., n:]], dim=-1)
    b_new = b + torch.einsum("...mn,n->...m", A_y, mu / s)
    return A_new, b_new


class StorageLayers:
    """One ``tbro.RobustLayer`` per set kind for the battery problem, built on first use."""

    def __init__(self, battery: BatteryParams | None = None, price_lower: float = 0.0,
                 price_upper: float = 1000.0, solver_args: dict[str, Any] | None = None) -> None:
        if not price_lower < price_upper:
            raise ValueError(
                f"price_lower, price_upper: need lower < upper, got {price_lower}, {price_upper}"
            )
        self.battery = battery or BatteryParams()
        self.price_lower, self.price_upper = float(price_lower), float(price_upper)
        self.solver_args = solver_args
        self._layers: dict[tuple[Any, ...], tbro.RobustLayer] = {}
        self.sets: dict[tuple[Any, ...], Any] = {}

    def make_set(self, set_kind: str, n_rows: int | None = None, n_aux: int | None = None) -> Any:
        """The tbro uncertainty set (in price units) for ``set_kind``."""
        n = self.battery.horizon
        if check_set_kind(set_kind) == "box":
            return tbro.BoxSet(n)
        if set_kind == "ellipsoid":
            return tbro.EllipsoidSet(n)
        if n_rows is None or n_aux is None:
            raise ValueError("n_rows, n_aux: required for the picnn set")
        return tbro.PICNNSet(n, n_rows, n_aux, lower=self.price_lower, upper=self.price_upper)

    def _key(self, set_kind: str, params: tuple[torch.Tensor, ...]) -> tuple[Any, ...]:
        if set_kind == "picnn":
            A = params[0]
            return (set_kind, A.shape[-2], A.shape[-1] - self.battery.horizon)
        return (set_kind,)

    def layer(self, set_kind: str, params: tuple[torch.Tensor, ...]) -> tbro.RobustLayer:
        """The (cached) layer matching the set kind and, for PICNN, the lift's dimensions."""
        key = self._key(check_set_kind(set_kind), params)
        if key not in self._layers:
            bp = battery_problem(self.battery)
            uset = self.make_set(set_kind, *key[1:])
            rp = tbro.robust_counterpart(bp.problem, uncertain=bp.parameters[0], uset=uset)
            self._layers[key] = tbro.RobustLayer(
                rp.problem, parameters=rp.parameters, variables=bp.variables,
                solver_args=self.solver_args,
            )
            self.sets[key] = uset
        return self._layers[key]

    def solve(self, set_kind: str, price_params: tuple[torch.Tensor, ...]) -> Any:
        """Robust dispatch for batched set parameters in price units -> ``tbro.LayerResult``."""
        return self.layer(set_kind, price_params)(*price_params)

    def bound_hits(self, set_kind: str, price_params: tuple[torch.Tensor, ...],
                   z_in: torch.Tensor, z_out: torch.Tensor, rtol: float = 1e-4) -> np.ndarray:
        """Per member: does the worst-case price at the decision touch the PICNN price bounds?

        Solves the inner max over the bounded set directly (one LP per member); a hit means the
        compactness guard shaped the decision. Returns a bool array (all False for box/ellipsoid).
        """
        B = z_in.shape[0]
        if set_kind != "picnn":
            return np.zeros(B, dtype=bool)
        n = self.battery.horizon
        d = (z_in - z_out).detach().double().numpy()
        A, b = (p.detach().double().numpy() for p in price_params)
        span = self.price_upper - self.price_lower
        hits = np.zeros(B, dtype=bool)
        for i in range(B):
            if not np.isfinite(d[i]).all():
                continue
            u, s = cp.Variable(n), cp.Variable(A.shape[-1] - n)
            cons = [A[i, :, :n] @ u + A[i, :, n:] @ s <= b[i], u >= self.price_lower,
                    u <= self.price_upper]
            prob = cp.Problem(cp.Maximize(d[i] @ u), cons)
            prob.solve(solver=cp.CLARABEL)
            if u.value is None:
                continue
            active = np.abs(d[i]) > 1e-4  # MW; ignores solver noise on idle hours
            near = (np.abs(u.value - self.price_lower) <= rtol * span) | (
                np.abs(u.value - self.price_upper) <= rtol * span
            )
            hits[i] = bool((near & active).any())
        return hits
