"""Battery-arbitrage problem of Donti et al. 2017 / Yeh et al. 2024, in price units ($/MWh).

Decisions per hour t = 1..T: charge z_in_t ∈ [0, c_in], discharge z_out_t ∈ [0, c_out], state of
charge after the hour z_soc_t ∈ [0, B] with z_soc_t = z_soc_{t-1} + eff·z_in_t − z_out_t and
z_soc_0 = B/2 (a constant, not a variable). Cost for prices y:

    yᵀ(z_in − z_out) + λ‖z_soc − B/2‖² + ε(‖z_in‖² + ‖z_out‖²)

Negative cost is profit. The price enters linearly, so the robust problem max_{y∈Ω} of it is built
by ``tbro.robust_counterpart`` from ``battery_problem``; ``box_robust_problem`` is the same thing
written out by hand (support function cᵀd + rᵀ|d| of a box) and serves as a check.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import torch


@dataclass(frozen=True)
class BatteryParams:
    """Battery constants (Donti et al.'s first (λ, ε) setting)."""

    capacity: float = 1.0
    charge_max: float = 0.5
    discharge_max: float = 0.2
    efficiency: float = 0.9
    soc_weight: float = 0.1
    throughput_weight: float = 0.05
    horizon: int = 24

    def __post_init__(self) -> None:
        for name in ("capacity", "charge_max", "discharge_max", "efficiency"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("soc_weight", "throughput_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.horizon < 1:
            raise ValueError(f"horizon: must be >= 1, got {self.horizon}")


@dataclass(frozen=True)
class BatteryProblem:
    """A cvxpy battery problem and its handles."""

    problem: cp.Problem
    z_in: cp.Variable
    z_out: cp.Variable
    z_soc: cp.Variable
    parameters: tuple[cp.Parameter, ...]

    @property
    def variables(self) -> list[cp.Variable]:
        return [self.z_in, self.z_out, self.z_soc]


def _variables_and_constraints(
    bp: BatteryParams, shape: tuple[int, ...]
) -> tuple[cp.Variable, cp.Variable, cp.Variable, list[cp.Constraint]]:
    z_in = cp.Variable(shape, name="z_in")
    z_out = cp.Variable(shape, name="z_out")
    z_soc = cp.Variable(shape, name="z_soc")
    half = bp.capacity / 2.0
    step = bp.efficiency * z_in - z_out
    if len(shape) == 1:
        dyn = [z_soc[0] == half + step[0], z_soc[1:] == z_soc[:-1] + step[1:]]
    else:
        dyn = [z_soc[:, 0] == half + step[:, 0], z_soc[:, 1:] == z_soc[:, :-1] + step[:, 1:]]
    cons = dyn + [
        z_in >= 0,
        z_in <= bp.charge_max,
        z_out >= 0,
        z_out <= bp.discharge_max,
        z_soc >= 0,
        z_soc <= bp.capacity,
    ]
    return z_in, z_out, z_soc, cons


def _regulariser(bp: BatteryParams, z_in: cp.Expression, z_out: cp.Expression,
                 z_soc: cp.Expression) -> cp.Expression:
    return (
        bp.soc_weight * cp.sum_squares(z_soc - bp.capacity / 2.0)
        + bp.throughput_weight * (cp.sum_squares(z_in) + cp.sum_squares(z_out))
    )


def battery_problem(bp: BatteryParams | None = None) -> BatteryProblem:
    """Nominal problem with the price vector as a cvxpy Parameter ``price`` (enters affinely)."""
    bp = bp or BatteryParams()
    price = cp.Parameter(bp.horizon, name="price")
    z_in, z_out, z_soc, cons = _variables_and_constraints(bp, (bp.horizon,))
    obj = price @ (z_in - z_out) + _regulariser(bp, z_in, z_out, z_soc)
    return BatteryProblem(cp.Problem(cp.Minimize(obj), cons), z_in, z_out, z_soc, (price,))


def box_robust_problem(bp: BatteryParams | None = None) -> BatteryProblem:
    """Hand-written robust counterpart over the box {c ± r}: cᵀd + rᵀ|d| + regulariser.

    Here d = z_in − z_out.

    Parameters: ``center`` (T,), ``radius`` (T,, nonneg). DPP, so it can also be a layer.
    """
    bp = bp or BatteryParams()
    center = cp.Parameter(bp.horizon, name="center")
    radius = cp.Parameter(bp.horizon, nonneg=True, name="radius")
    z_in, z_out, z_soc, cons = _variables_and_constraints(bp, (bp.horizon,))
    d = z_in - z_out
    obj = center @ d + radius @ cp.abs(d) + _regulariser(bp, z_in, z_out, z_soc)
    return BatteryProblem(
        cp.Problem(cp.Minimize(obj), cons), z_in, z_out, z_soc, (center, radius)
    )


@dataclass(frozen=True)
class DispatchSolution:
    """Per-day dispatch arrays (D, T) and the per-day cost (D,)."""

    z_in: np.ndarray
    z_out: np.ndarray
    z_soc: np.ndarray
    cost: np.ndarray


def perfect_foresight(prices: np.ndarray, bp: BatteryParams | None = None,
                      solver: str = "CLARABEL") -> DispatchSolution:
    """Optimal dispatch with the true prices known, for every day at once (one separable solve)."""
    bp = bp or BatteryParams()
    y = np.asarray(prices, dtype=np.float64)
    if y.ndim == 1:
        y = y[None, :]
    if y.ndim != 2 or y.shape[1] != bp.horizon:
        raise ValueError(f"prices: expected shape (D, {bp.horizon}), got {np.shape(prices)}")
    if not np.isfinite(y).all():
        raise ValueError("prices: contains NaN or inf")
    z_in, z_out, z_soc, cons = _variables_and_constraints(bp, y.shape)
    obj = cp.sum(cp.multiply(y, z_in - z_out)) + _regulariser(bp, z_in, z_out, z_soc)
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=solver)
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise RuntimeError(f"perfect_foresight: solver status {prob.status}")
    zi, zo, zs = z_in.value, z_out.value, z_soc.value
    return DispatchSolution(zi, zo, zs, realised_cost_np(y, zi, zo, zs, bp))


def realised_cost_np(prices: np.ndarray, z_in: np.ndarray, z_out: np.ndarray, z_soc: np.ndarray,
                     bp: BatteryParams | None = None) -> np.ndarray:
    """Cost of a dispatch under the true prices, per day (last axis = hours)."""
    bp = bp or BatteryParams()
    half = bp.capacity / 2.0
    return (
        np.sum(prices * (z_in - z_out), axis=-1)
        + bp.soc_weight * np.sum((z_soc - half) ** 2, axis=-1)
        + bp.throughput_weight * (np.sum(z_in**2, axis=-1) + np.sum(z_out**2, axis=-1))
    )


def realised_cost(prices: torch.Tensor, z_in: torch.Tensor, z_out: torch.Tensor,
                  z_soc: torch.Tensor, bp: BatteryParams | None = None) -> torch.Tensor:
    """Torch version of ``realised_cost_np`` (differentiable in the dispatch), shape (B,)."""
    bp = bp or BatteryParams()
    half = bp.capacity / 2.0
    return (
        (prices * (z_in - z_out)).sum(-1)
        + bp.soc_weight * ((z_soc - half) ** 2).sum(-1)
        + bp.throughput_weight * ((z_in**2).sum(-1) + (z_out**2).sum(-1))
    )
