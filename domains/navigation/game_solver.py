"""The planner's fast exact solver: nature's side of the search game, with path rows generated.

The planner LP (``min_λ Σ_i max_{m_i∈Ω_i} (Wᵀλ)ᵀm_i + cᵀλ``, built by the robust-counterpart
builder in :mod:`tbro_domains.navigation.planner`) has, by LP duality, the same value as
nature's LP over the sets' lifts ``A_i [m_i; σ_i] ≤ b_i``:

    max_{t, m_i ∈ Δ^V, σ_i}  t   s.t.   t + Σ_i D_kᵀ m_i ≤ c_k + nΓ   for every path k

(``w_k = Γ1 − D_k`` and ``1ᵀm_i = 1``), whose row multipliers are the plan ``λ*``. Only a dozen
paths carry weight, so the rows are generated: solve with a few paths, price every path of the
library against the current ``m*`` (one sparse product), add the most violated rows and re-solve
from the previous basis (HiGHS dual simplex), until no path of the library beats the value —
which certifies optimality for the full library (the stopping test *is* "no pure path does better
against m*"). The value's gradient is the envelope derivative: ``∂v/∂b_i = ξ_i``,
``∂v/∂A_i = −ξ_i [m_i*; σ_i*]ᵀ``, ``∂v/∂c = λ*`` (``ξ_i`` the lift rows' multipliers), exact
wherever the LP's solution is unique; ``λ*`` and ``m*`` are piecewise constant and carry no
gradient (the planner's ``temperature > 0`` path smooths them instead).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import highspy
import numpy as np
import scipy.sparse as sp
import torch

from tbro_domains.navigation.path_library import PathLibrary

_INF = highspy.kHighsInf


@dataclass
class WarmStart:
    """What one member's solve leaves for the next (e.g. the next step of an episode): its
    generated path rows, in order, and the final simplex basis. The next solve starts from
    these rows and, when the LP has the same shape, from this basis — exact either way (the
    pricing test decides optimality), only faster."""

    active: np.ndarray
    basis: Any = None


@dataclass
class GameSolution:
    """One member's solution: value, plan λ (K,), beliefs m (n, V), lift multipliers ξ (n, R),
    lift points x = [m; σ] (n, V + n_aux), the generated path set and the iterations."""

    value: float
    lam: np.ndarray
    beliefs: np.ndarray
    xi: np.ndarray
    x: np.ndarray
    active: np.ndarray
    iterations: int
    warm: WarmStart | None = None


class GameSolver:
    """Row generation for nature's LP of one planner configuration (CPU, HiGHS, per member).

    ``initial`` paths start the row set (the best paths against the uniform belief; default 64,
    256 for libraries of 2,000 paths or more), ``add`` rows join per round (32 / 64), ``tol`` is
    the pricing tolerance (relative to ``1 + |value|``).
    """

    def __init__(self, library: PathLibrary, n_targets: int, n_rows: int, n_aux: int,
                 initial: int | None = None, add: int | None = None, tol: float = 1e-9,
                 max_rounds: int = 200) -> None:
        self.lib = library
        self.n, self.R, self.n_aux = int(n_targets), int(n_rows), int(n_aux)
        big = library.K >= 2000  # measured: (64, 32) up to E = 10, τ = 6; (256, 64) at (20, 8)
        self.initial = int(initial if initial is not None else (256 if big else 64))
        self.add = int(add if add is not None else (64 if big else 32))
        if self.initial < 1 or self.add < 1:
            raise ValueError(f"initial and add must be >= 1, got {self.initial}, {self.add}")
        self.tol, self.max_rounds = tol, max_rounds
        V = library.V
        self.cols_per = V + self.n_aux
        self.ncol = 1 + self.n * self.cols_per
        self.D = library.D.tocsr()
        self.Dt = sp.csr_matrix(library.D.T)
        # path rows: t + Σ_i D_kᵀ m_i — column indices and values of every path, precomputed
        self._row_idx: list[np.ndarray] = []
        self._row_val: list[np.ndarray] = []
        for k in range(library.K):
            lo, hi = self.D.indptr[k], self.D.indptr[k + 1]
            cols, vals = self.D.indices[lo:hi], self.D.data[lo:hi]
            idx = [np.array([0])] + [1 + i * self.cols_per + cols for i in range(self.n)]
            self._row_idx.append(np.concatenate(idx).astype(np.int32))
            self._row_val.append(np.concatenate([[1.0]] + [vals] * self.n))
        uniform = np.full(V, 1.0 / V)
        self._start_order = np.argsort(-(self.D @ uniform), kind="stable")

    def _highs(self) -> Any:
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("primal_feasibility_tolerance", 1e-10)
        h.setOptionValue("dual_feasibility_tolerance", 1e-10)
        # measured on the planner LPs: presolve and scaling cost more than they save
        # (benchmarks/planner_speed.py; 8.7 ms -> 3.5 ms at E = 5, tau = 4)
        h.setOptionValue("presolve", "off")
        h.setOptionValue("simplex_scale_strategy", 0)
        return h

    def _model(self, A: np.ndarray, b: np.ndarray) -> tuple[Any, list[tuple[np.ndarray, ...]]]:
        """Nature's LP without path rows. Rows of a lift with a single non-zero (``σ ≥ 0``)
        become column bounds; returns the model and, per target, how to read its ``ξ`` back."""
        n, R, V, cp_ = self.n, self.R, self.lib.V, self.cols_per
        lower = np.full(self.ncol, -_INF)
        upper = np.full(self.ncol, _INF)
        nonzero = A != 0                                       # (n, R, C)
        nnz = nonzero.sum(-1)
        col = nonzero.argmax(-1)
        coef = np.take_along_axis(A, col[..., None], -1)[..., 0]
        single = nnz == 1
        starts, index, value, row_up, row_lo, maps = [], [], [], [], [], []
        count = 0
        ones = np.ones(V)
        for i in range(n):
            keep_b = np.zeros(R, dtype=bool)          # one bound per column and side
            for mask in (single[i] & (coef[i] > 0), single[i] & (coef[i] < 0)):
                rows = np.flatnonzero(mask)
                if rows.size:
                    _, first = np.unique(col[i, rows], return_index=True)
                    keep_b[rows[first]] = True
            off = 1 + i * cp_
            bnd = np.flatnonzero(keep_b)
            cb, ab = col[i, bnd], coef[i, bnd]
            bound = b[i, bnd] / ab
            up, lo = ab > 0, ab < 0
            lower[off : off + V] = 0.0                        # m_i ≥ 0
            np.maximum.at(lower, off + cb[lo], bound[lo])
            np.minimum.at(upper, off + cb[up], bound[up])
            rows = np.flatnonzero(~keep_b)
            r_nz, c_nz = np.nonzero(nonzero[i, rows])         # row-major: sorted by row
            starts.append(count + np.r_[0, np.cumsum(nnz[i, rows])[:-1]] if rows.size
                          else np.zeros(0, dtype=np.int64))
            starts.append(np.array([count + r_nz.size]))
            index += [off + c_nz, off + np.arange(V)]         # the lift rows, then 1ᵀm_i = 1
            value += [A[i, rows[r_nz], c_nz], ones]
            count += r_nz.size + V
            row_up.append(np.r_[b[i, rows], 1.0])
            row_lo.append(np.r_[np.full(rows.size, -_INF), 1.0])
            maps.append((rows, bnd, off + cb, ab))
        lp = highspy.HighsLp()
        lp.num_col_ = self.ncol
        lp.num_row_ = int(sum(len(r) for r in row_up))
        cost = np.zeros(self.ncol)
        cost[0] = -1.0                                         # maximise t
        lp.col_cost_, lp.col_lower_, lp.col_upper_ = cost, lower, upper
        lp.row_lower_, lp.row_upper_ = np.concatenate(row_lo), np.concatenate(row_up)
        lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
        lp.a_matrix_.start_ = np.r_[np.concatenate(starts), count].astype(np.int32)
        lp.a_matrix_.index_ = np.concatenate(index).astype(np.int32)
        lp.a_matrix_.value_ = np.concatenate(value)
        h = self._highs()
        h.passModel(lp)
        return h, maps

    def solve_member(self, A: np.ndarray, b: np.ndarray, c: np.ndarray,
                     start: WarmStart | np.ndarray | None = None) -> GameSolution | str:
        """Solve one member; returns the solution or a failure reason. ``start``: a
        :class:`WarmStart` (rows and basis) or just path indices to start the rows from."""
        n, R, V, cp_ = self.n, self.R, self.lib.V, self.cols_per
        K = self.lib.K
        shift = n * self.lib.Gamma
        h, maps = self._model(A, b)
        base_rows = h.getNumRow()
        active: list[int] = []
        in_set = np.zeros(K, dtype=bool)
        basis = None
        if isinstance(start, WarmStart):
            start, basis = start.active, start.basis
        first = self._start_order[: self.initial] if start is None else np.asarray(
            start, dtype=np.int64)
        self._add_rows(h, first, c, shift, active, in_set)
        if basis is not None and len(basis.col_status) == self.ncol \
                and len(basis.row_status) == h.getNumRow():
            h.setBasis(basis)
        rounds = 0
        while True:
            h.run()
            status = h.getModelStatus()
            if status != highspy.HighsModelStatus.kOptimal:
                return f"HiGHS status {h.modelStatusToString(status)}"
            sol = h.getSolution()
            xv = np.asarray(sol.col_value)
            t = xv[0]
            ms = np.stack([xv[1 + i * cp_ : 1 + i * cp_ + V] for i in range(n)])
            J = c + shift - self.D @ ms.sum(0)           # every path against m*
            viol = J < t - self.tol * (1.0 + abs(t))
            viol &= ~in_set
            rounds += 1
            if not viol.any():
                break
            if rounds >= self.max_rounds:
                return f"row generation did not converge in {self.max_rounds} rounds"
            cand = np.flatnonzero(viol)
            pick = cand[np.argsort(J[cand], kind="stable")[: self.add]]
            self._add_rows(h, pick, c, shift, active, in_set)
        row_dual = np.asarray(sol.row_dual)
        col_dual = np.asarray(sol.col_dual)
        lam = np.zeros(K)
        lam[active] = -row_dual[base_rows:]
        xs = np.stack([xv[1 + i * cp_ : 1 + (i + 1) * cp_] for i in range(n)])
        xi = np.zeros((n, R))
        offset = 0
        for i, (rows, bnd, cols, coef) in enumerate(maps):
            xi[i, rows] = -row_dual[offset : offset + len(rows)]
            xi[i, bnd] = -col_dual[cols] / coef               # a bound's multiplier, per row
            offset += len(rows) + 1
        warm = WarmStart(np.asarray(active), h.getBasis())
        return GameSolution(float(t), lam, ms, xi, xs, np.asarray(active), rounds, warm)

    def _add_rows(self, h: Any, paths: np.ndarray, c: np.ndarray, shift: float,
                  active: list[int], in_set: np.ndarray) -> None:
        paths = [int(k) for k in paths if not in_set[k]]
        if not paths:
            return
        starts, idx, val = [], [], []
        nnz = 0
        for k in paths:
            starts.append(nnz)
            idx.append(self._row_idx[k])
            val.append(self._row_val[k])
            nnz += len(self._row_idx[k])
        up = np.array([c[k] + shift for k in paths])
        h.addRows(len(paths), np.full(len(paths), -_INF), up, nnz,
                  np.array(starts, dtype=np.int32), np.concatenate(idx), np.concatenate(val))
        active.extend(paths)
        in_set[paths] = True


class _GameValue(torch.autograd.Function):
    """(A, b, c) → (value, λ, beliefs, ok); the value's backward is the envelope derivative."""

    @staticmethod
    def forward(ctx: Any, A: torch.Tensor, b: torch.Tensor, c: torch.Tensor,
                solver: GameSolver, starts: list[WarmStart | np.ndarray | None] | None
                ) -> tuple[torch.Tensor, ...]:
        Bn, n = A.shape[0], A.shape[1]
        K, V = solver.lib.K, solver.lib.V
        An, bn, cn = (t.detach().cpu().numpy() for t in (A, b, c))
        value = np.full(Bn, np.nan)
        lam = np.full((Bn, K), np.nan)
        beliefs = np.full((Bn, n, V), np.nan)
        xi = np.zeros((Bn, n, solver.R))
        xs = np.zeros((Bn, n, solver.cols_per))
        ok = np.zeros(Bn, dtype=bool)
        reasons, actives, iters, warms = [], [], [], []
        for j in range(Bn):
            out = solver.solve_member(An[j], bn[j], cn[j],
                                      None if starts is None else starts[j])
            if isinstance(out, str):
                reasons.append(f"member {j}: {out}")
                actives.append(np.zeros(0, dtype=np.int64))
                warms.append(None)
                continue
            ok[j] = True
            value[j], lam[j], beliefs[j], xi[j], xs[j] = out.value, out.lam, out.beliefs, out.xi, out.x
            actives.append(out.active)
            iters.append(out.iterations)
            warms.append(out.warm)
        solver.last_reasons, solver.last_active, solver.last_iterations = reasons, actives, iters
        solver.last_warm = warms
        ctx.save_for_backward(torch.from_numpy(xi), torch.from_numpy(xs), torch.from_numpy(lam),
                              torch.from_numpy(ok))
        to = lambda a: torch.from_numpy(a).to(A)  # noqa: E731
        lam_t, bel_t, ok_t = to(lam), to(beliefs), torch.from_numpy(ok)
        ctx.mark_non_differentiable(lam_t, bel_t, ok_t)
        return to(value), lam_t, bel_t, ok_t

    @staticmethod
    def backward(ctx: Any, gv: torch.Tensor, *_: Any) -> tuple[Any, ...]:
        xi, xs, lam, ok = ctx.saved_tensors
        g = torch.where(ok, torch.nan_to_num(gv), torch.zeros_like(gv)).to(xi)
        gA = -g.view(-1, 1, 1, 1) * xi.unsqueeze(-1) * xs.unsqueeze(-2)
        gb = g.view(-1, 1, 1) * xi
        gc = g.view(-1, 1) * torch.nan_to_num(lam)
        return gA.to(gv), gb.to(gv), gc.to(gv), None, None


def solve_game(solver: GameSolver, A: torch.Tensor, b: torch.Tensor, c: torch.Tensor,
               starts: list[WarmStart | np.ndarray | None] | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batched ``(value, λ, beliefs, ok)``; A (B, n, R, V + n_aux), b (B, n, R), c (B, K)."""
    return _GameValue.apply(A, b, c, solver, starts)
