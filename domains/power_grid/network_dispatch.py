"""Robust battery dispatch on a 3-phase feeder whose price *and* net load are uncertain.

One day of T hours. The uncertain data (the layer's parameter, physical units) are three profiles
``y = [price (T) | load factor ℓ (T) | PV factor π (T)]``: the day-ahead price ($/MWh), the feeder
load as a multiple of the nominal loads, and PV output as a fraction of the installed peak. The
decision is each battery's charge and discharge power per hour (equal on the battery's phases).

Per hour t and bus-phase row r, with injections positive into the network (LinDistFlow,
``w = w_src + R p + X q``):

    p_t = −ℓ_t P_nom + π_t P_pv + B (p_dis,t − p_ch,t),     q_t = −ℓ_t Q_nom + Q_cap
    w_t = w_src + R Q_cap + ℓ_t a + π_t b + G (p_dis,t − p_ch,t),   a = −R P_nom − X Q_nom,
                                                                    b = R P_pv,  G = R B
    (v_min + m⁻_r)² ≤ w_t,r + s⁻_t,r,   w_t,r − s⁺_t,r ≤ (v_max − m⁺_r)²,   s ≥ 0   (soft)

with per-row margins m⁺, m⁻ for LinDistFlow's error against the nonlinear flow (measured against
OpenDSS over the data, ``margins.py``).

The objective is the battery's energy bill ``Σ_t price_t · S_b · dt · Σ_b n_φ (p_ch − p_dis)``
plus a penalty per p.u.-hour of voltage-magnitude violation — ``penalty = (under, over)`` $, the
cost of the curtailment that would avoid it (load shedding for under-voltage, PV curtailment for
over-voltage; see the domain's config) — (a slack in w of δ is a violation of about δ / (2 v_lim)
in |V|) plus a small quadratic regulariser on the powers. The cost of
serving the load is not part of it: it does not depend on the decision, and pricing it would make
the price × load term bilinear in the uncertain data. The price enters the objective and the net
load the constraints, both affinely, so ``tbro.robust_counterpart`` gives the exact robust
problem: the worst-case bill over the price block and, per voltage row, the worst-case voltage over
the net-load block — a robust dispatch keeps headroom for the net-load it cannot rule out, so it
is *not* a nominal dispatch at a shifted price.

Voltage rows that no battery action and no net load within ``load_range`` × ``pv_range`` can push
past a limit are dropped (exact for sets inside those ranges; stated in the report), which keeps
each solve small.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import torch

T_DEFAULT = 24


@dataclass
class NetworkDispatchProblem:
    """The nominal cvxpy problem and handles to its pieces (scaled variables, see the model)."""

    problem: cp.Problem
    data: cp.Parameter  # y = [price | load factor | PV factor], (3T,)
    x_ch: cp.Variable
    x_dis: cp.Variable
    slack: cp.Variable | None
    rows: np.ndarray  # (k, 3): (hour, row, +1 upper / -1 lower) of each kept voltage limit


class NetworkDispatchModel:
    """Constant matrices of the day-ahead dispatch on ``network`` (see the module docstring).

    ``network`` provides ``rows``, ``v_min``/``v_max``, ``s_base_mva``, ``batteries``,
    ``nominal_loads()``, ``capacitor_q()``, ``pv_rows()`` and ``battery_matrix()``; ``flow`` is its
    linear power flow (``w_src``, ``R``, ``X``). ``margin_hi`` / ``margin_lo`` (p.u. of |V|, one
    number or one per row) tighten the limits to absorb LinDistFlow's error against the nonlinear
    flow; rows with no impedance to the source (the regulator's output) are exact and get none.
    ``penalty = (under, over)``: $ per p.u.-hour of violation below v_min /
    above v_max. ``reg``: weight ($ per p.u.²) of the quadratic regulariser on the battery powers.
    """

    def __init__(self, network: Any, flow: Any, horizon: int = T_DEFAULT, dt_h: float = 1.0,
                 margin_hi: float | np.ndarray = 0.0, margin_lo: float | np.ndarray = 0.0,
                 penalty: tuple[float, float] = (50_000.0, 1_000.0), reg: float = 10.0,
                 load_range: tuple[float, float] = (0.0, 1.6),
                 pv_range: tuple[float, float] = (0.0, 1.0),
                 price_scale: float = 30.0) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if not dt_h > 0:
            raise ValueError(f"dt_h must be > 0, got {dt_h}")
        n_rows = len(network.rows)
        margins = []
        for name, m in (("margin_hi", margin_hi), ("margin_lo", margin_lo)):
            a = np.asarray(m, dtype=float)
            if a.ndim > 1 or (a.ndim == 1 and a.size != n_rows):
                raise ValueError(f"{name} must be one number or one per row ({n_rows}), got "
                                 f"shape {a.shape}")
            if not (np.all(a >= 0) and np.all(a < 0.05)):
                raise ValueError(f"{name} must lie in [0, 0.05) p.u., got {m}")
            margins.append(np.broadcast_to(a, (n_rows,)).copy())
        if len(penalty) != 2 or not all(float(x) >= 0 for x in penalty) or not reg >= 0:
            raise ValueError(f"penalty must be (under, over) >= 0 and reg >= 0, got {penalty}, "
                             f"{reg}")
        for name, (lo, hi) in (("load_range", load_range), ("pv_range", pv_range)):
            if not lo <= hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")
        if not network.batteries:
            raise ValueError("network.batteries: the dispatch needs at least one battery")
        self.network, self.flow = network, flow
        self.T, self.dt = int(horizon), float(dt_h)
        self.margin_hi, self.margin_lo = margins
        self.penalty_under, self.penalty_over = float(penalty[0]), float(penalty[1])
        self.reg = float(reg)
        self.load_range, self.pv_range = tuple(map(float, load_range)), tuple(map(float, pv_range))
        R, X = np.asarray(flow.R, float), np.asarray(flow.X, float)
        p_nom, q_nom = (np.asarray(a, float) for a in network.nominal_loads())
        self.p_nom, self.q_nom = p_nom, q_nom
        self.q_cap = np.asarray(network.capacitor_q(), float)
        self.p_pv = np.asarray(network.pv_rows(), float)
        self.B = np.asarray(network.battery_matrix(), float)  # (n_rows, nb)
        self.w_base = np.asarray(flow.w_src, float) + R @ self.q_cap  # (n_rows,)
        self.a_load = -(R @ p_nom) - X @ q_nom
        self.b_pv = R @ self.p_pv
        self.G = R @ self.B
        bats = network.batteries
        self.n_phases = np.array([len(b.phases) for b in bats], float)
        self.p_max = np.array([b.p_max for b in bats], float)
        self.e0 = np.array([b.e0 for b in bats], float)
        self.e_min = np.array([b.e_min for b in bats], float)
        self.e_max = np.array([b.e_max for b in bats], float)
        self.eta_c = np.array([b.eta_c for b in bats], float)
        self.eta_d = np.array([b.eta_d for b in bats], float)
        self.s_base = float(network.s_base_mva)
        self.v_min, self.v_max = float(network.v_min), float(network.v_max)
        # rows with no impedance to the source (the regulator's output) are exact in LinDistFlow
        # (w = tap²): no margin there, or a fixed tap just under v_max would read as a violation
        self.exact = ~(np.abs(R).sum(1) + np.abs(X).sum(1) > 0)
        self.margin_hi = np.where(self.exact, 0.0, self.margin_hi)
        self.margin_lo = np.where(self.exact, 0.0, self.margin_lo)
        self.w_lo = (self.v_min + self.margin_lo) ** 2
        self.w_hi = (self.v_max - self.margin_hi) ** 2
        #: $ per unit of slack in w (a slack δ in w is ≈ δ / (2 v) in |V|)
        self.slack_cost_hi = self.penalty_over * self.dt / (2 * self.v_max)
        self.slack_cost_lo = self.penalty_under * self.dt / (2 * self.v_min)
        # $ per objective unit: one price_scale $/MWh times the fleet's full power for dt
        self.obj_scale = float(self.dt * price_scale * self.s_base
                               * max(float(self.n_phases @ self.p_max), 1e-3))
        self.keep = self._kept_rows()

    @property
    def n_batteries(self) -> int:
        """Number of batteries."""
        return int(self.p_max.size)

    @property
    def n_data(self) -> int:
        """Length of the uncertain data vector, 3T."""
        return 3 * self.T

    # ---------------------------------------------------------------------------- structure
    def _kept_rows(self) -> np.ndarray:
        """Rows (r, sign) whose voltage can cross a limit for some net load in the ranges."""
        reach = np.abs(self.G) @ self.p_max
        lo_l, hi_l = self.load_range
        lo_p, hi_p = self.pv_range
        ext = [self.w_base + l * self.a_load + p * self.b_pv
               for l in (lo_l, hi_l) for p in (lo_p, hi_p)]
        w_max = np.max(ext, axis=0) + reach
        w_min = np.min(ext, axis=0) - reach
        up = np.nonzero(w_max > self.w_hi)[0]
        down = np.nonzero(w_min < self.w_lo)[0]
        return np.concatenate([np.stack([up, np.ones_like(up)], 1),
                               np.stack([down, -np.ones_like(down)], 1)]).astype(int)

    def split(self, y: np.ndarray | torch.Tensor) -> tuple[Any, Any, Any]:
        """``(price, load factor, PV factor)``, each (..., T), from data (..., 3T)."""
        T = self.T
        if y.shape[-1] != 3 * T:
            raise ValueError(f"data must have {3 * T} values in its last dimension (price, load, "
                             f"PV for {T} hours), got shape {tuple(y.shape)}")
        return y[..., :T], y[..., T:2 * T], y[..., 2 * T:]

    # ---------------------------------------------------------------------------- cvxpy problem
    def build(self) -> NetworkDispatchProblem:
        """The nominal problem (DPP in the data parameter)."""
        T, nb, dt = self.T, self.n_batteries, self.dt
        y = cp.Parameter(3 * T, name="grid_data")
        price, load, pv = y[:T], y[T:2 * T], y[2 * T:]
        scale = np.where(self.p_max > 0, self.p_max, 1.0)[:, None]
        x_ch = cp.Variable((nb, T), name="x_ch")
        x_dis = cp.Variable((nb, T), name="x_dis")
        p_ch, p_dis = cp.multiply(scale, x_ch), cp.multiply(scale, x_dis)
        bound = (self.p_max / scale[:, 0])[:, None]
        cons: list[cp.Constraint] = [x_ch >= 0, x_dis >= 0, x_ch <= bound, x_dis <= bound]
        lower = np.tril(np.ones((T, T)))
        flow = (cp.multiply((dt * self.n_phases * self.eta_c)[:, None], p_ch)
                - cp.multiply((dt * self.n_phases / self.eta_d)[:, None], p_dis))
        energy = self.e0[:, None] + flow @ lower.T
        cons += [energy >= self.e_min[:, None], energy <= self.e_max[:, None],
                 energy[:, T - 1] == self.e0]
        k = 1.0 / self.obj_scale
        # battery energy bought per hour (MWh): S_b dt Σ_b n_φ (p_ch − p_dis)
        bought = (self.s_base * dt) * (self.n_phases @ (p_ch - p_dis))
        objective = price @ (k * bought)
        objective = objective + (k * self.reg) * (cp.sum_squares(p_ch) + cp.sum_squares(p_dis))
        slack = None
        keep = self.keep
        rows = np.zeros((0, 3), int)
        if keep.size:
            r_idx, sign = keep[:, 0], keep[:, 1]
            rows = np.array([(t, r, s) for t in range(T) for r, s in zip(r_idx, sign,
                                                                          strict=True)], int)
            slack = cp.Variable(len(rows), nonneg=True, name="voltage_slack")
            net = p_dis - p_ch  # (nb, T)
            gnet = self.G[r_idx] @ net  # (k, T)
            n_k = len(r_idx)
            for t in range(T):
                for sgn in (1, -1):
                    j = np.nonzero(sign == sgn)[0]
                    if not j.size:
                        continue
                    r = r_idx[j]
                    # index every summand (not the sum): the robust builder splits the row into
                    # its terms and sees that only the net-load terms carry uncertain data
                    w = (self.w_base[r] + load[t] * self.a_load[r] + pv[t] * self.b_pv[r]
                         + gnet[j, t])
                    s_t = slack[t * n_k + j]
                    cons.append(w - s_t <= self.w_hi[r] if sgn > 0 else w + s_t >= self.w_lo[r])
            cost = np.where(rows[:, 2] > 0, self.slack_cost_hi, self.slack_cost_lo)
            objective = objective + (k * cost) @ slack
        prob = cp.Problem(cp.Minimize(objective), cons)
        return NetworkDispatchProblem(prob, y, x_ch, x_dis, slack, rows)

    # ---------------------------------------------------------------------------- evaluation
    def powers(self, x_ch: torch.Tensor, x_dis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Physical per-phase powers (p.u.) from the layer's scaled variables (..., nb, T)."""
        s = torch.as_tensor(np.where(self.p_max > 0, self.p_max, 1.0), dtype=x_ch.dtype)[:, None]
        return s * x_ch, s * x_dis

    def voltages_sq(self, y: torch.Tensor, p_ch: torch.Tensor, p_dis: torch.Tensor) -> torch.Tensor:
        """LinDistFlow squared voltages (..., T, n_rows) of a dispatch under data ``y``."""
        _, load, pv = self.split(y)
        dt = p_ch.dtype
        G = torch.as_tensor(self.G, dtype=dt)
        w = (torch.as_tensor(self.w_base, dtype=dt)
             + load[..., None] * torch.as_tensor(self.a_load, dtype=dt)
             + pv[..., None] * torch.as_tensor(self.b_pv, dtype=dt)
             + torch.einsum("rb,...bt->...tr", G, p_dis - p_ch))
        return w

    def violation_pu_h(self, v: torch.Tensor) -> torch.Tensor:
        """p.u.-hours of |V| outside [v_min, v_max] (no margin), summed over rows and hours."""
        under, over = self.violations(v)
        return under + over

    def violations(self, v: torch.Tensor, v_hi: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(under, over)`` p.u.-hours of ``v`` (..., T, n_rows) below v_min / of ``v_hi``
        (default ``v``) above v_max, summed over rows and hours."""
        v_hi = v if v_hi is None else v_hi
        return (self.dt * torch.relu(self.v_min - v).sum((-1, -2)),
                self.dt * torch.relu(v_hi - self.v_max).sum((-1, -2)))

    def corrected_voltages(self, y: torch.Tensor, p_ch: torch.Tensor, p_dis: torch.Tensor
                           ) -> tuple[torch.Tensor, torch.Tensor]:
        """LinDistFlow's |V| moved by the margins, ``(sqrt(w) − m⁻, sqrt(w) + m⁺)``: the
        voltages the LP guards against (its estimate of the nonlinear flow's worst error)."""
        v = self.voltages_sq(y, p_ch, p_dis).clamp_min(1e-6).sqrt()
        return (v - torch.as_tensor(self.margin_lo, dtype=v.dtype),
                v + torch.as_tensor(self.margin_hi, dtype=v.dtype))

    def energy_cost(self, price: torch.Tensor, p_ch: torch.Tensor, p_dis: torch.Tensor) -> torch.Tensor:
        """The battery's energy bill ($) under ``price`` ($/MWh, (..., T))."""
        n = torch.as_tensor(self.n_phases, dtype=p_ch.dtype)
        bought = self.s_base * self.dt * torch.einsum("b,...bt->...t", n, p_ch - p_dis)
        return (price * bought).sum(-1)

    def realised_cost(self, y: torch.Tensor, p_ch: torch.Tensor, p_dis: torch.Tensor,
                      v: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Realised cost of a dispatch under the true data ``y`` (..., 3T), in $.

        ``v``: voltage magnitudes (..., T, n_rows) from a power flow (e.g. OpenDSS); by default
        LinDistFlow's voltages moved by the margins (:meth:`corrected_voltages`; differentiable,
        used in training). Returns ``energy``, ``under`` / ``over`` / ``violation`` (p.u.-h),
        ``penalty`` ($), ``reg`` ($) and ``total`` = energy + penalty + reg.
        """
        price, _, _ = self.split(y)
        if v is None:
            under, over = self.violations(*self.corrected_voltages(y, p_ch, p_dis))
        else:
            under, over = self.violations(v)
        energy = self.energy_cost(price, p_ch, p_dis)
        reg = self.reg * (p_ch.pow(2).sum((-1, -2)) + p_dis.pow(2).sum((-1, -2)))
        pen = self.penalty_under * under + self.penalty_over * over
        return {"energy": energy, "under": under, "over": over, "violation": under + over,
                "penalty": pen, "reg": reg, "total": energy + pen + reg}

    def soc(self, p_ch: np.ndarray, p_dis: np.ndarray) -> np.ndarray:
        """Battery energies (nb, T+1) including the initial one."""
        flow = self.dt * self.n_phases[:, None] * (self.eta_c[:, None] * np.asarray(p_ch)
                                                   - np.asarray(p_dis) / self.eta_d[:, None])
        return np.concatenate([self.e0[:, None], self.e0[:, None] + np.cumsum(flow, axis=1)], 1)

    def check(self, p_ch: np.ndarray, p_dis: np.ndarray) -> dict[str, float]:
        """Largest violation of every hard limit of one dispatch (nb, T): power bounds, SOC
        window, and E_T = E_0 (0 means satisfied)."""
        p_ch, p_dis = np.asarray(p_ch, float), np.asarray(p_dis, float)
        e = self.soc(p_ch, p_dis)
        pm = self.p_max[:, None]
        return {"power_lower": float(max(0.0, -p_ch.min(), -p_dis.min())),
                "power_upper": float(max(0.0, (p_ch - pm).max(), (p_dis - pm).max())),
                "soc_lower": float(max(0.0, (self.e_min[:, None] - e).max())),
                "soc_upper": float(max(0.0, (e - self.e_max[:, None]).max())),
                "terminal": float(np.abs(e[:, -1] - self.e0).max())}

    def solve_point(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Nominal dispatch at the data ``y`` (3T,) by Clarabel: ``(p_ch, p_dis, value $)`` —
        at the true data, the perfect-foresight dispatch."""
        y = np.asarray(y, float)
        self.split(y)
        if not np.all(np.isfinite(y)):
            raise ValueError("data contains NaN or inf values")
        if not hasattr(self, "_point"):
            self._point = self.build()
        dp = self._point
        dp.data.value = y
        dp.problem.solve(solver=cp.CLARABEL)
        if dp.problem.status != "optimal":
            raise RuntimeError(f"nominal dispatch: solver status {dp.problem.status}")
        s = np.where(self.p_max > 0, self.p_max, 1.0)[:, None]
        return s * dp.x_ch.value, s * dp.x_dis.value, float(dp.problem.value * self.obj_scale)
