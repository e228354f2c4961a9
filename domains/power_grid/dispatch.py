"""Battery dispatch on the LinDistFlow feeder: the nominal cvxpy problem, its robust layer, checks.

Decision: per-battery, per-phase charge and discharge powers ``p_ch, p_dis`` (n_b, T), equal on the
three phases of a unit. Everything else is an affine expression of them:

    p_inj = p_dis - p_ch - p_load  (per node and phase),   q_inj = -q_load
    w_t   = w_nom,t + G (p_dis,t - p_ch,t)         (G = R B: sensitivity at battery nodes)
    E_t   = E_0 + dt * sum_{s<=t} (3 eta_c p_ch,s - 3 p_dis,s / eta_d),   E_T = E_0
    p0_t  = S_b * (sum of loads_t - 3 * 1^T (p_dis,t - p_ch,t))           (substation import, MW)

The price enters in standardised units, y = mu + sigma * u, so the uncertainty set lives where the
predictor works and the problem stays well scaled. Nominal objective
``dt * sum_t (mu + sigma u_t) p0_t + reg * (||p_ch||^2 + ||p_dis||^2)`` (divided by ``obj_scale``
for conditioning, as are the variables by ``p_max``); ``u`` enters affinely, so
``tbro.robust_counterpart`` turns it into the worst case over a box (c^T z + rho^T |z|) or a
PICNN set.
Voltage rows that cannot bind for any battery power within limits are dropped (exact: they are
implied by the power bounds), which keeps each solve small.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import torch

from tbro_domains.power_grid.feeder import Feeder, LinDistFlow


@dataclass
class DispatchProblem:
    """The nominal cvxpy problem and handles to its pieces.

    The decision variables are *scaled*: ``x_ch = p_ch / p_max`` in [0, 1] (per battery), and the
    objective is divided by ``obj_scale`` ($), so the cone program is well conditioned. Without
    this, diffcp's iterative (LSQR) derivative was visibly wrong against finite differences.
    ``p_ch``/``p_dis``/``p0`` are the physical expressions (p.u. per phase, MW).
    """

    problem: cp.Problem
    price: cp.Parameter  # standardised uncertain prices u (T,)
    x_ch: cp.Variable
    x_dis: cp.Variable
    p_ch: cp.Expression
    p_dis: cp.Expression
    p0: cp.Expression
    loads: cp.Parameter | None  # (T, 3(n-1)) per-phase active loads when loads are parameters
    n_voltage_rows: int
    obj_scale: float


class DispatchModel:
    """Constant matrices of the dispatch problem: one feeder, horizon and price standardisation."""

    def __init__(
        self,
        feeder: Feeder,
        horizon: int = 24,
        start_hour: int = 0,
        price_mean: float = 0.0,
        price_scale: float = 1.0,
        reg: float = 100.0,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if not np.isfinite(price_mean):
            raise ValueError(f"price_mean must be finite, got {price_mean}")
        if not (np.isfinite(price_scale) and price_scale > 0):
            raise ValueError(f"price_scale must be finite and > 0, got {price_scale}")
        if not (np.isfinite(reg) and reg >= 0):
            raise ValueError(f"reg must be finite and >= 0, got {reg}")
        if not feeder.batteries:
            raise ValueError("feeder.batteries: the dispatch problem needs at least one battery")
        self.feeder = feeder
        self.T = int(horizon)
        self.start_hour = int(start_hour)
        self.price_mean = float(price_mean)
        self.price_scale = float(price_scale)
        self.reg = float(reg)
        self.lin = LinDistFlow.from_feeder(feeder)
        n = feeder.n_nodes - 1
        nb = len(feeder.batteries)
        # B: battery b adds its per-phase power to the three rows of its node
        B = np.zeros((3 * n, nb))
        for b, bat in enumerate(feeder.batteries):
            B[3 * (bat.node - 1) : 3 * bat.node, b] = 1.0
        self.G = self.lin.R @ B  # (3n, nb)
        p_load, q_load = feeder.loads(np.arange(self.start_hour, self.start_hour + self.T))
        self.p_load = p_load[:, 1:, :].reshape(self.T, 3 * n)  # (T, 3n), nodes 1..n-1
        self.q_load = q_load[:, 1:, :].reshape(self.T, 3 * n)
        self.load_total = feeder.s_base_mva * self.p_load.sum(axis=1)  # (T,) MW
        self.w_nom = self.lin.w0 - self.p_load @ self.lin.R.T - self.q_load @ self.lin.X.T  # (T, 3n)
        self.p_max = np.array([b.p_max for b in feeder.batteries])
        self.e0 = np.array([b.e0 for b in feeder.batteries])
        self.e_min = np.array([b.e_min for b in feeder.batteries])
        self.e_max = np.array([b.e_max for b in feeder.batteries])
        self.eta_c = np.array([b.eta_c for b in feeder.batteries])
        self.eta_d = np.array([b.eta_d for b in feeder.batteries])
        self.power_scale = np.where(self.p_max > 0, self.p_max, 1.0)
        #: $ per objective unit: one standardised price unit times the fleet's full power for dt
        self.obj_scale = float(
            feeder.dt_h * self.price_scale * 3 * feeder.s_base_mva * max(self.p_max.sum(), 1e-3)
        )
        self.w_lo = feeder.v_min**2
        self.w_hi = feeder.v_max**2

    @property
    def n_batteries(self) -> int:
        return len(self.feeder.batteries)

    # ------------------------------------------------------------------------------ cvxpy problem
    def _voltage_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, row) pairs whose voltage can leave [v_min^2, v_max^2] for some battery power."""
        reach = np.abs(self.G) @ self.p_max  # (3n,)
        lo = self.w_nom - reach[None, :]
        hi = self.w_nom + reach[None, :]
        t, r = np.nonzero((lo < self.w_lo) | (hi > self.w_hi))
        return t, r

    def build(self, loads_as_parameter: bool = False, prune: bool = True) -> DispatchProblem:
        """Build the nominal problem (DPP). Prices are always a parameter; loads optionally."""
        T, nb = self.T, self.n_batteries
        sb, dt = self.feeder.s_base_mva, self.feeder.dt_h
        u = cp.Parameter(T, name="price")
        x_ch = cp.Variable((nb, T), name="x_ch")
        x_dis = cp.Variable((nb, T), name="x_dis")
        scale = self.power_scale[:, None]
        p_ch = cp.multiply(scale, x_ch)
        p_dis = cp.multiply(scale, x_dis)
        net = p_dis - p_ch  # (nb, T) per-phase battery injection
        bound = (self.p_max / self.power_scale)[:, None]
        cons = [x_ch >= 0, x_dis >= 0, x_ch <= bound, x_dis <= bound]
        # state of charge after each hour
        lower = np.tril(np.ones((T, T)))
        flow = cp.multiply(3 * dt * self.eta_c[:, None], p_ch) - cp.multiply(
            3 * dt / self.eta_d[:, None], p_dis
        )
        energy = self.e0[:, None] + flow @ lower.T
        cons += [
            energy >= self.e_min[:, None],
            energy <= self.e_max[:, None],
            energy[:, T - 1] == self.e0,
        ]
        loads = None
        if loads_as_parameter:
            n3 = self.p_load.shape[1]
            loads = cp.Parameter((T, n3), name="p_load", value=self.p_load)
            w = self.lin.w0 - (self.lin.R @ loads.T) - (self.q_load @ self.lin.X.T).T + self.G @ net
            cons += [w >= self.w_lo, w <= self.w_hi]
            # the total load enters through a variable pinned to it, so that price x load is
            # parameter x variable (DPP) rather than a product of two parameters
            load_total = cp.Variable(T, name="load_total")
            cons.append(load_total == sb * cp.sum(loads, axis=1))
            p0 = load_total - 3 * sb * cp.sum(net, axis=0)
            n_rows = 2 * w.size
        else:
            if prune:
                t_idx, r_idx = self._voltage_rows()
            else:
                t_idx, r_idx = np.nonzero(np.ones_like(self.w_nom, dtype=bool))
            n_rows = 0
            if t_idx.size:
                w_all = self.G @ net  # (3n, T)
                flat = cp.vec(w_all, order="F")  # index r + 3n * t
                sel = r_idx + self.G.shape[0] * t_idx
                w_sel = flat[sel] + self.w_nom[t_idx, r_idx]
                cons += [w_sel >= self.w_lo, w_sel <= self.w_hi]
                n_rows = 2 * sel.size
            p0 = self.load_total - 3 * sb * cp.sum(net, axis=0)
        k = 1.0 / self.obj_scale
        objective = (
            (k * dt * self.price_mean) * cp.sum(p0)
            + u @ ((k * dt * self.price_scale) * p0)
            + (k * self.reg) * (cp.sum_squares(p_ch) + cp.sum_squares(p_dis))
        )
        prob = cp.Problem(cp.Minimize(objective), cons)
        return DispatchProblem(prob, u, x_ch, x_dis, p_ch, p_dis, p0, loads, n_rows, self.obj_scale)

    def build_box_counterpart(
        self,
    ) -> tuple[cp.Problem, cp.Parameter, cp.Parameter, DispatchProblem]:
        """Hand-written box robust counterpart (reference for tests): u in [c - rho, c + rho].

        max_{u in box} u^T z = c^T z + rho^T |z|, z = dt * sigma * p0, rho declared nonneg (DPP).
        """
        dp = self.build()
        T, dt = self.T, self.feeder.dt_h
        c = cp.Parameter(T, name="center")
        rho = cp.Parameter(T, nonneg=True, name="radius")
        k = 1.0 / self.obj_scale
        z = (k * dt * self.price_scale) * dp.p0
        obj = (
            (k * dt * self.price_mean) * cp.sum(dp.p0)
            + c @ z
            + rho @ cp.abs(z)
            + (k * self.reg) * (cp.sum_squares(dp.p_ch) + cp.sum_squares(dp.p_dis))
        )
        return cp.Problem(cp.Minimize(obj), dp.problem.constraints), c, rho, dp

    def powers(self, x_ch: torch.Tensor, x_dis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Physical powers (p.u. per phase) from the layer's scaled variables (..., nb, T)."""
        s = torch.as_tensor(self.power_scale, dtype=x_ch.dtype, device=x_ch.device)[:, None]
        return s * x_ch, s * x_dis

    # ------------------------------------------------------------------------------ evaluation
    def substation_import(self, p_ch: torch.Tensor, p_dis: torch.Tensor) -> torch.Tensor:
        """p0 (B, T) in MW from battery powers (B, nb, T)."""
        load = torch.as_tensor(self.load_total, dtype=p_ch.dtype, device=p_ch.device)
        return load - 3 * self.feeder.s_base_mva * (p_dis - p_ch).sum(dim=-2)

    def realised_cost(self, prices: torch.Tensor, p_ch: torch.Tensor, p_dis: torch.Tensor) -> torch.Tensor:
        """Cost of a dispatch under true prices ($/MWh, (B, T)): energy cost + the regulariser."""
        p0 = self.substation_import(p_ch, p_dis)
        energy = self.feeder.dt_h * (prices * p0).sum(-1)
        return energy + self.reg * (p_ch.pow(2).sum((-1, -2)) + p_dis.pow(2).sum((-1, -2)))

    def energy_cost(self, prices: torch.Tensor, p_ch: torch.Tensor, p_dis: torch.Tensor) -> torch.Tensor:
        """Energy cost only, dt * sum_t y_t p0_t (B,)."""
        return self.feeder.dt_h * (prices * self.substation_import(p_ch, p_dis)).sum(-1)

    def no_battery_cost(self, prices: torch.Tensor) -> torch.Tensor:
        """Energy cost with idle batteries (B,): the reference the batteries save against."""
        load = torch.as_tensor(self.load_total, dtype=prices.dtype)
        return self.feeder.dt_h * (prices * load).sum(-1)

    def perfect_foresight_cost(self, prices: np.ndarray) -> np.ndarray:
        """Realised cost ($) of the dispatch that knows the true prices ($/MWh, (N, T)): the
        decision-quality floor that robust dispatches are compared against (regret)."""
        prices = np.atleast_2d(np.asarray(prices, dtype=float))
        if prices.shape[-1] != self.T:
            raise ValueError(f"prices must have horizon {self.T}, got shape {prices.shape}")
        if not np.all(np.isfinite(prices)):
            raise ValueError("prices contains NaN or inf values")
        dp = self.build()
        out = np.empty(len(prices))
        for i, y in enumerate(prices):
            dp.price.value = (y - self.price_mean) / self.price_scale
            dp.problem.solve(solver=cp.CLARABEL)
            if dp.problem.status != "optimal":
                raise RuntimeError(f"perfect-foresight dispatch {i}: solver status {dp.problem.status}")
            out[i] = dp.problem.value * self.obj_scale
        return out

    def check(self, p_ch: np.ndarray, p_dis: np.ndarray, tol: float = 1e-6) -> dict[str, float]:
        """Largest violation of every limit for one dispatch (nb, T), on the full (unpruned) model.

        Returns a dict of nonneg violation magnitudes (0 means satisfied): power bounds, SOC window,
        E_T = E_0, and squared-voltage limits at every node, phase and hour.
        """
        p_ch = np.asarray(p_ch, float)
        p_dis = np.asarray(p_dis, float)
        dt = self.feeder.dt_h
        out: dict[str, float] = {}
        out["power_lower"] = float(max(0.0, -p_ch.min(), -p_dis.min()))
        out["power_upper"] = float(
            max(0.0, (p_ch - self.p_max[:, None]).max(), (p_dis - self.p_max[:, None]).max())
        )
        flow = 3 * dt * (self.eta_c[:, None] * p_ch - p_dis / self.eta_d[:, None])
        energy = self.e0[:, None] + np.cumsum(flow, axis=1)
        out["soc_lower"] = float(max(0.0, (self.e_min[:, None] - energy).max()))
        out["soc_upper"] = float(max(0.0, (energy - self.e_max[:, None]).max()))
        out["terminal"] = float(np.abs(energy[:, -1] - self.e0).max())
        w = self.voltages_sq(p_ch, p_dis)
        out["voltage_lower"] = float(max(0.0, (self.w_lo - w).max()))
        out["voltage_upper"] = float(max(0.0, (w - self.w_hi).max()))
        return out

    def voltages_sq(self, p_ch: np.ndarray, p_dis: np.ndarray) -> np.ndarray:
        """Squared voltages (T, 3(n-1)) of a dispatch from the full LinDistFlow map."""
        net = np.asarray(p_dis, float) - np.asarray(p_ch, float)
        return self.w_nom + (self.G @ net).T

    def soc(self, p_ch: np.ndarray, p_dis: np.ndarray) -> np.ndarray:
        """Battery energies (nb, T+1) including the initial one."""
        dt = self.feeder.dt_h
        flow = 3 * dt * (self.eta_c[:, None] * np.asarray(p_ch) - np.asarray(p_dis) / self.eta_d[:, None])
        return np.concatenate([self.e0[:, None], self.e0[:, None] + np.cumsum(flow, axis=1)], axis=1)
