"""The QP-form backend: a sparse interior-point QP solve and an exact active-set KKT adjoint.

The problem is canonicalised once (:class:`~tbro.layers.canonical.CanonicalProblem`, QP form: the
quadratic objective stays a matrix, no epigraph cones) and each batch member is solved — LPs by
HiGHS, QPs by PIQP, the faster ones here (``benchmarks/results/lp_solvers.md``); Clarabel if those
are not installed, or as a retry when their answer fails the residual check;
``solver_args={"solver": "clarabel" | "piqp" | "highs"}`` forces one — in the form
``min ½xᵀPx + qᵀx  s.t.  A x + s = b, s ∈ {0}ᵐᵉ × R₊ᵐⁱ``. The value is computed in
torch from ``(P, q, x)``, so its gradient follows from the solution's.

Backward (per member). With the active set ``𝒜`` (equalities and the inequalities whose dual
exceeds their slack), the optimality conditions ``Px + q + A_𝒜ᵀ z_𝒜 = 0``, ``A_𝒜 x = b_𝒜`` are
differentiated; for an incoming gradient ``g = ∂L/∂x`` one sparse solve of the symmetric system

    [ P    A_𝒜ᵀ ] [u]   [g]
    [ A_𝒜   0   ] [v] = [0]

gives ``∂L/∂q = −u``, ``∂L/∂P = −½(u xᵀ + x uᵀ)``, ``∂L/∂A_𝒜 = −(z uᵀ + v xᵀ)``, ``∂L/∂b_𝒜 = v``
(zero on inactive rows). This is the exact derivative wherever strict complementarity holds, i.e.
almost everywhere. Where an inequality's dual and slack are within ``AMBIGUOUS_RATIO`` of each
other (an interior-point solve near a degenerate point leaves both small, e.g. dual 1.2e-4 and
slack 3.7e-6 on the IEEE-13 PICNN layer), "dual exceeds slack" can pick the wrong set; those rows
are settled by polishing (:func:`settle_active_set`): the equality-constrained QP of the set is
solved and an ambiguous row leaves the set if its multiplier comes out negative, joins it if its
slack does. The system is factorised once by QDLDL with a tiny quasi-definite
regularisation ``diag(δ, −δ)`` and refined iteratively against the exact matrix; where it is
singular and inconsistent (a degenerate LP vertex) the member is listed in
``last_backward_notes``. (SciPy's SuperLU was tried first and segfaulted on such singular KKT
systems of the power-grid PICNN layer.)

Small problems (``solver_args["dense"]``, by default when ``m·n ≤`` :data:`DENSE_AUTO_MAX_ENTRIES`)
skip SciPy: dense arrays from precomputed indices, PIQP's dense interface, and the same
regularised KKT system factorised by a dense LU (:class:`DenseKKTSystem`); 1.03–1.34× faster on
the planner's S-MON game (``benchmarks/results/layer_speed_small_qp.md``), slower above the threshold.

``smoothing = ρ > 0`` adds ``½ρ‖x‖²`` over all canonical variables: an LP's solution map is
piecewise constant (zero gradients almost everywhere); the smoothed problem has a unique, smooth
solution that converges to an LP solution as ρ → 0. The value returned is the smoothed one.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import clarabel
import cvxpy as cp
import numpy as np
import qdldl
import scipy.linalg as sla
import scipy.sparse as sp
import torch

from tbro.layers.backend import BackendOutput, LayerBackend
from tbro.layers.canonical import CanonicalProblem, canonical_qp
from tbro.layers.residuals import DEFAULT_RESIDUAL_TOL, residuals

DEFAULT_CLARABEL_ARGS: dict[str, Any] = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                                         "tol_feas": 1e-10, "tol_ktratio": 1e-8,
                                         "max_iter": 200}
"""Clarabel's settings in the QP backend (tight: the backward pass needs an accurate point)."""
DEFAULT_PIQP_ARGS: dict[str, Any] = {"eps_abs": 1e-10, "eps_rel": 1e-10,
                                     "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-10,
                                     "max_iter": 250}
"""PIQP's settings in the QP backend (the default solver for QPs)."""
_SETTING_NAMES = set(dir(clarabel.DefaultSettings()))

try:  # PIQP is the faster QP solver here (measured in benchmarks/layer_speed.py); optional
    import piqp

    _PIQP_NAMES = set(dir(piqp.SparseSolver().settings))
except ImportError:  # pragma: no cover - exercised only without piqp installed
    piqp = None
    _PIQP_NAMES = set()
try:  # HiGHS solves LPs (P = 0) fastest from n ≈ 500 on (benchmarks/results/lp_solvers.md)
    import highspy
except ImportError:  # pragma: no cover
    highspy = None
DEFAULT_HIGHS_ARGS: dict[str, Any] = {"primal_feasibility_tolerance": 1e-10,
                                      "dual_feasibility_tolerance": 1e-10,
                                      "ipm_optimality_tolerance": 1e-10}
"""HiGHS's settings in the QP backend (the default solver for LPs)."""
QP_SOLVERS = tuple(n for n, mod in (("piqp", piqp), ("clarabel", clarabel), ("highs", highspy))
                   if mod is not None)


def clarabel_settings(args: dict[str, Any]) -> clarabel.DefaultSettings:
    """Clarabel settings from a dict; an unknown key is an error naming it."""
    st = clarabel.DefaultSettings()
    st.verbose = False
    for k, v in args.items():
        if k not in _SETTING_NAMES or k.startswith("_"):
            raise ValueError(f"solver_args: unknown Clarabel setting {k!r}")
        setattr(st, k, v)
    return st


def piqp_solver(args: dict[str, Any], dense: bool = False) -> Any:
    """A PIQP solver (sparse, or ``dense``) with settings from a dict; an unknown key is an
    error naming it."""
    solver = piqp.DenseSolver() if dense else piqp.SparseSolver()
    for k, v in args.items():
        if k not in _PIQP_NAMES or k.startswith("_"):
            raise ValueError(f"solver_args: unknown PIQP setting {k!r}")
        setattr(solver.settings, k, v)
    solver.settings.verbose = False
    return solver


def highs_solver(args: dict[str, Any]) -> Any:
    """A silent HiGHS instance with options from a dict; an unknown option is an error."""
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    for k, v in args.items():
        if h.setOptionValue(k, v) != highspy.HighsStatus.kOk:
            raise ValueError(f"solver_args: unknown or invalid HiGHS option {k!r}={v!r}")
    return h


def solve_lp_highs(settings: dict[str, Any], q: np.ndarray, a: sp.csc_matrix, b: np.ndarray,
                   nz: int, info: dict[str, int] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """``min qᵀx s.t. a x ≤ b`` (the first ``nz`` rows as equalities) by HiGHS.

    Returns ``(x, z, s, status)`` in the solver form ``a x + s = b``: duals ``z = −y`` of
    HiGHS's row duals, ``s`` the slack, ``status`` "Solved" or HiGHS's model status. ``info``,
    if given, receives the simplex and interior-point iteration counts.
    """
    n = a.shape[1]
    h = highs_solver(settings)
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n, a.shape[0]
    lp.col_cost_ = q
    lp.col_lower_ = np.full(n, -highspy.kHighsInf)
    lp.col_upper_ = np.full(n, highspy.kHighsInf)
    lower = np.full(a.shape[0], -highspy.kHighsInf)
    lower[:nz] = b[:nz]
    lp.row_lower_, lp.row_upper_ = lower, b.copy()
    m = sp.csc_matrix(a)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = m.indptr, m.indices, m.data
    h.passModel(lp)
    h.run()
    status = h.getModelStatus()
    if info is not None:
        hi = h.getInfo()
        info.update(simplex=int(hi.simplex_iteration_count), ipm=int(hi.ipm_iteration_count))
    sol = h.getSolution()
    x = np.asarray(sol.col_value, dtype=float)
    z = -np.asarray(sol.row_dual, dtype=float)
    s = np.maximum(b - np.asarray(sol.row_value, dtype=float), 0.0)
    s[:nz] = 0.0
    ok = status == highspy.HighsModelStatus.kOptimal and x.size == n
    return x, z, s, "Solved" if ok else str(status)


def split_solver_args(args: dict[str, Any], default: str | None = None
                      ) -> tuple[str, dict[str, Any]]:
    """``(solver name, that solver's settings with its defaults)`` from layer solver_args."""
    args = dict(args)
    args.pop("residual_tol", None)
    name = args.pop("solver", default or QP_SOLVERS[0])
    if name not in QP_SOLVERS:
        raise ValueError(f"solver_args: solver must be one of {list(QP_SOLVERS)}, got {name!r}")
    defaults = {"piqp": DEFAULT_PIQP_ARGS, "clarabel": DEFAULT_CLARABEL_ARGS,
                "highs": DEFAULT_HIGHS_ARGS}[name]
    return name, {**defaults, **args}


DENSE_AUTO_MAX_ENTRIES = 20_000
"""``solver_args["dense"] = "auto"`` (the default) solves a problem with PIQP's dense interface
when its constraint matrix has at most this many entries (m·n): there the SciPy assembly of
every member costs more than the solve (``benchmarks/results/layer_speed_small_qp.md``)."""


def pop_dense(args: dict[str, Any]) -> tuple[bool | str, dict[str, Any]]:
    """``(dense, the other solver_args)``; ``dense`` is True, False or ``"auto"``."""
    args = dict(args)
    dense = args.pop("dense", "auto")
    if dense not in (True, False, "auto"):
        raise ValueError(f"solver_args: dense must be True, False or 'auto', got {dense!r}")
    return dense, args


def make_settings(name: str, settings: dict[str, Any]) -> Any:
    """Build (and so validate) a solver's settings object."""
    return {"piqp": piqp_solver, "clarabel": clarabel_settings, "highs": highs_solver}[name](
        settings)


def clarabel_cones(dims: Any) -> list[Any]:
    cones: list[Any] = []
    if dims.zero:
        cones.append(clarabel.ZeroConeT(dims.zero))
    if dims.nonneg:
        cones.append(clarabel.NonnegativeConeT(dims.nonneg))
    for k in dims.soc:
        cones.append(clarabel.SecondOrderConeT(k))
    return cones


def drop_explicit_zeros(*matrices: sp.csc_matrix) -> None:
    """Drop the stored zeros of one member's sparse matrices, in place.

    A cvxpy Parameter matrix is structurally dense (every entry is a slot of the canonical
    data), however sparse its values: a PICNN lift fills 1-2 % of the storage layer's canonical
    ``A``, its structure 9-17 %. Solvers factorise stored zeros as non-zeros, so the solve costs
    what the dense structure's would (PIQP 16x slower on the storage PICNN at hidden 64,
    ``benchmarks/results/storage_picnn_solve.md``). The adjoint works on the canonical structure
    (``A_rows``, ``A_cols``), so every entry keeps its gradient.
    """
    for m in matrices:
        m.eliminate_zeros()


class KKTSystem:
    """The active-set KKT system ``[[P, Aᵀ], [A, 0]] [u; v] = [g; 0]`` of one member.

    Solved by a sparse LDLᵀ factorisation (QDLDL) of the quasi-definite regularisation
    ``[[P + δI, Aᵀ], [A, −δI]]`` followed by iterative refinement against the exact matrix, so the
    result solves the unregularised system whenever it is solvable. The factorisations are kept,
    so a second right-hand side (GVM's second surrogate, a second ``autograd.grad``) costs only
    the triangular solves.
    """

    def __init__(self, p: sp.csc_matrix, a_act: sp.csc_matrix, refine: int = 8) -> None:
        self.n, self.k = p.shape[0], a_act.shape[0]
        self.kkt = (sp.bmat([[p, a_act.T], [a_act, None]], format="csc") if self.k
                    else sp.csc_matrix(p))
        self.scale = max(1.0, float(abs(self.kkt).max()) if self.kkt.nnz else 1.0)
        self.refine = refine
        self._factors: dict[float, Any] = {}

    def _factor(self, rel_delta: float) -> Any:
        if rel_delta not in self._factors:
            delta = rel_delta * self.scale
            reg = sp.diags(np.concatenate([np.full(self.n, delta), np.full(self.k, -delta)]),
                           format="csc")
            try:
                self._factors[rel_delta] = qdldl.Solver((self.kkt + reg).tocsc())
            except RuntimeError:  # a zero pivot: the caller retries with a larger δ
                self._factors[rel_delta] = None
        return self._factors[rel_delta]

    def _solve_factor(self, factor: Any, rhs: np.ndarray) -> np.ndarray:
        return factor.solve(rhs)

    def _dense(self) -> np.ndarray:
        return self.kkt.toarray()

    def solve(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(u, v, residual)`` with the relative residual of the exact system (large only for
        a singular, inconsistent one)."""
        return self.solve_rhs(np.concatenate([g, np.zeros(self.k)]))

    def solve_rhs(self, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """:meth:`solve` for a full right-hand side ``[g; h]``."""
        kkt, n = self.kkt, self.n
        norm = 1.0 + float(np.abs(rhs).max())
        best, best_res = None, np.inf
        for rel_delta in (1e-9, 1e-7, 1e-5):
            factor = self._factor(rel_delta)
            if factor is None:
                continue
            sol = self._solve_factor(factor, rhs)
            for _ in range(self.refine):
                r = rhs - kkt @ sol
                if float(np.abs(r).max()) / norm < 1e-13:
                    break
                sol = sol + self._solve_factor(factor, r)
            res = float(np.abs(rhs - kkt @ sol).max()) / norm
            if res < best_res:
                best, best_res = sol, res
            if res < 1e-10:
                break
        if best is None:  # last resort for tiny or pathological systems: dense least squares
            best = np.linalg.lstsq(self._dense(), rhs, rcond=None)[0]
            best_res = float(np.abs(rhs - kkt @ best).max()) / norm
        return best[:n], best[n:], best_res


class DenseKKTSystem(KKTSystem):
    """:class:`KKTSystem` for a small member given as dense arrays: the same regularised
    factorisation (dense LU) and iterative refinement against the exact matrix, no SciPy
    sparse assembly."""

    def __init__(self, p: np.ndarray, a_act: np.ndarray, refine: int = 8) -> None:
        self.n, self.k = p.shape[0], a_act.shape[0]
        kkt = np.zeros((self.n + self.k, self.n + self.k))
        kkt[: self.n, : self.n] = p
        kkt[: self.n, self.n :] = a_act.T
        kkt[self.n :, : self.n] = a_act
        self.kkt = kkt
        self.scale = max(1.0, float(np.abs(kkt).max()) if kkt.size else 1.0)
        self.refine = refine
        self._factors: dict[float, Any] = {}

    def _factor(self, rel_delta: float) -> Any:
        if rel_delta not in self._factors:
            delta = rel_delta * self.scale
            reg = self.kkt.copy()
            idx = np.arange(self.n + self.k)
            reg[idx, idx] += np.concatenate([np.full(self.n, delta), np.full(self.k, -delta)])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", sla.LinAlgWarning)
                lu = sla.lu_factor(reg, check_finite=False)
            ok = bool(np.all(np.isfinite(lu[0]))) and bool(np.all(np.diag(lu[0]) != 0))
            self._factors[rel_delta] = lu if ok else None
        return self._factors[rel_delta]

    def _solve_factor(self, factor: Any, rhs: np.ndarray) -> np.ndarray:
        return sla.lu_solve(factor, rhs, check_finite=False)

    def _dense(self) -> np.ndarray:
        return self.kkt


#: an inequality whose dual and slack are within this factor of each other is ambiguous: the
#: solve's tolerance does not tell whether it is active, and :func:`settle_active_set` decides
AMBIGUOUS_RATIO = 1e4


def settle_active_set(
    p: Any, a: Any, b: np.ndarray, q: np.ndarray, z: np.ndarray, s: np.ndarray, nz: int, nn: int,
    dense: bool, max_iter: int = 4,
) -> tuple[np.ndarray, KKTSystem, str | None]:
    """``(active rows, their KKT system, note)`` of one member's solution ``(z, s)``.

    Equalities are active, an inequality is active where its dual exceeds its slack. Rows where
    neither exceeds the other by ``AMBIGUOUS_RATIO`` are then checked by polishing: the
    equality-constrained QP ``min ½xᵀPx + qᵀx s.t. A_𝒜 x = b_𝒜`` is solved on the set's KKT
    system, an ambiguous active row with a negative multiplier leaves it, an ambiguous inactive
    row with a negative slack joins it, until neither happens (at most ``max_iter`` times;
    otherwise the first set is kept, with a note). Unambiguous rows never move, so a degenerate
    vertex's non-unique multipliers on them do not matter; a member without ambiguous rows costs
    nothing extra (the returned system is the adjoint's)."""
    def system(act: np.ndarray) -> KKTSystem:
        idx = np.flatnonzero(act)
        return DenseKKTSystem(p, a[idx]) if dense else KKTSystem(p, sp.csc_matrix(a[idx]))

    m = a.shape[0]
    act = np.zeros(m, dtype=bool)
    act[:nz] = True
    zi, si = z[nz : nz + nn], s[nz : nz + nn]
    act[nz : nz + nn] = zi > si
    amb = nz + np.flatnonzero((zi < AMBIGUOUS_RATIO * si) & (si < AMBIGUOUS_RATIO * zi))
    first = system(act)
    if not amb.size:
        return act, first, None
    tz = 1e-9 * max(1.0, float(np.abs(z).max()))
    ts = 1e-9 * max(1.0, float(np.abs(b).max()))
    cur, kkt = act.copy(), first
    for _ in range(max_iter):
        idx = np.flatnonzero(cur)
        xh, zh, _res = kkt.solve_rhs(np.concatenate([-q, b[idx]]))
        zfull = np.zeros(m)
        zfull[idx] = zh
        sh = b - a @ xh
        drop = amb[cur[amb] & (zfull[amb] < -tz)]
        add = amb[~cur[amb] & (sh[amb] < -ts)]
        if not drop.size and not add.size:
            return cur, kkt, None
        cur[drop] = False
        cur[add] = True
        kkt = system(cur)
    return act, first, (f"{amb.size} ambiguous inequalities not settled by polishing in "
                        f"{max_iter} steps; dual > slack kept")


class _QPSolve(torch.autograd.Function):
    """(P values, q, [A|b] values) → (x, ok); the backward pass is the KKT adjoint."""

    @staticmethod
    def forward(ctx: Any, p_vals: torch.Tensor | None, q: torch.Tensor, a_vals: torch.Tensor,
                backend: QPBackend, args: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        canon = backend.canon
        bsz, n = q.shape[0], canon.n
        pv = None if p_vals is None else p_vals.detach().cpu().numpy()
        qv = q.detach().cpu().numpy()
        av = a_vals.detach().cpu().numpy()
        xs = np.full((bsz, n), np.nan)
        zs = np.full((bsz, canon.m), np.nan)
        members: list[tuple[Any, ...] | None] = []
        reasons: list[str] = []
        tol = args.get("residual_tol", backend.residual_tol)
        dense_opt, args = pop_dense(args)
        name, settings = split_solver_args(args, backend.default_solver)
        make_settings(name, settings)  # bad names raise here
        if name == "highs" and (pv is not None and np.any(pv) or backend.smoothing):
            raise ValueError("solver_args: HiGHS solves LPs only; this problem has a quadratic "
                             "objective (or smoothing)")
        # retry with Clarabel only when the caller did not tune the solver's own settings
        chain = [name, "clarabel"] if name != "clarabel" and not (set(args) - {"solver",
                                                                               "residual_tol"}) \
            else [name]
        dense = name == "piqp" and (dense_opt is True or (
            dense_opt == "auto" and canon.m * canon.n <= DENSE_AUTO_MAX_ENTRIES))
        ctx.dense = backend.last_dense = dense
        diag = np.arange(n)
        for i in range(bsz):
            if dense:
                p, a, b = canon.dense_matrices(None if pv is None else pv[i], av[i])
                if backend.smoothing:
                    p[diag, diag] += backend.smoothing
            else:
                p, a, b = canon.matrices(None if pv is None else pv[i], av[i])
                if backend.smoothing:
                    p = (p + backend.smoothing * sp.eye(n, format="csc")).tocsc()
                drop_explicit_zeros(p, a)
            qi = np.ascontiguousarray(qv[i, :-1])
            tried = []
            for solver in chain:
                sol_args = settings if solver == name else DEFAULT_CLARABEL_ARGS
                if dense and solver == "piqp":
                    x, z, s, status = backend.solve_member_dense(sol_args, p, qi, a, b)
                elif dense:  # the retry solver takes sparse matrices
                    x, z, s, status = backend.solve_member(solver, sol_args, sp.csc_matrix(p),
                                                           qi, sp.csc_matrix(a), b)
                else:
                    x, z, s, status = backend.solve_member(solver, sol_args, p, qi, a, b)
                why = None if x is None else residuals(p, qi, a, b, canon.dims, x, z).failure(tol)
                if x is not None and status in ("Solved", "AlmostSolved") and why is None:
                    break
                tried.append(f"{solver} status {status}" + (f"; {why}" if why else ""))
                x = None
            if x is None:
                members.append(None)
                reasons.append(f"member {i}: " + ", then ".join(tried))
                continue
            xs[i] = x
            zs[i] = z
            members.append((p, a, b, qi, x, z, s))
        ctx.members = members
        ctx.kkt = {}
        ctx.canon = canon
        ctx.has_p = p_vals is not None
        ctx.backend = backend
        backend.last_reasons = reasons
        backend.last_duals = zs
        ok = torch.tensor([m is not None for m in members], dtype=torch.bool)
        ctx.mark_non_differentiable(ok)
        return torch.from_numpy(xs).to(q), ok

    @staticmethod
    def backward(ctx: Any, gx: torch.Tensor, _gok: torch.Tensor) -> tuple[Any, ...]:
        canon: CanonicalProblem = ctx.canon
        g_all = gx.detach().cpu().numpy()
        bsz = g_all.shape[0]
        gq = np.zeros((bsz, canon.n + 1))
        ga = np.zeros((bsz, len(canon.A_indices)))
        gp = np.zeros((bsz, len(canon.P_indices))) if ctx.has_p else None
        nz, nn = canon.dims.zero, canon.dims.nonneg
        notes = []
        for i, mem in enumerate(ctx.members):
            if mem is None or not np.any(g_all[i]):
                continue
            p, a, b, qi, x, z, s = mem
            if i not in ctx.kkt:  # kept for a second backward through the same solve
                active, system, note = settle_active_set(p, a, b, qi, z, s, nz, nn, ctx.dense)
                ctx.kkt[i] = (np.flatnonzero(active), system)
                if note:
                    notes.append(f"member {i}: {note}")
            idx, system = ctx.kkt[i]
            u, v, kres = system.solve(g_all[i])
            if kres > 1e-8:
                notes.append(f"member {i}: singular KKT system (residual {kres:.1e}); the gradient "
                             "is that of the regularised system")
            gq[i, :-1] = -u
            # dL/dA'_𝒜 = −(z uᵀ + v xᵀ) on A's structure; dL/db'_𝒜 = v
            zf = np.zeros(canon.m)
            vf = np.zeros(canon.m)
            zf[idx] = z[idx]
            vf[idx] = v
            rows, cols = canon.A_rows, canon.A_cols
            gad = -(zf[rows] * u[cols] + vf[rows] * x[cols])
            # the values are those of cvxpy's A = −A'
            ga[i, : canon._b_start] = -gad
            ga[i, canon._b_start :] = vf[canon.b_rows]
            if gp is not None:
                pr, pc = canon.P_rows, canon.P_cols
                gp[i] = -0.5 * (u[pr] * x[pc] + x[pr] * u[pc])
        ctx.backend.last_backward_notes = notes
        ref = gx
        return (None if gp is None else torch.from_numpy(gp).to(ref), torch.from_numpy(gq).to(ref),
                torch.from_numpy(ga).to(ref), None, None)


class QPBackend(LayerBackend):
    """LP/QP problems: PIQP / Clarabel in QP form, exact active-set KKT adjoint, checked ``ok``.

    ``solver_args``: ``solver`` ("highs" for LPs and "piqp" for QPs by default, or "clarabel"),
    that solver's settings (e.g. PIQP's ``max_iter``, ``eps_abs``; Clarabel's ``max_iter``,
    ``tol_gap_rel``; HiGHS options), ``residual_tol`` and ``dense`` (True, False or ``"auto"``,
    the default: PIQP's dense interface, dense assembly and a dense LU adjoint for problems
    whose constraint matrix has at most :data:`DENSE_AUTO_MAX_ENTRIES` entries; same solution
    and gradients, less per-member overhead). Defaults: :data:`DEFAULT_PIQP_ARGS`,
    :data:`DEFAULT_CLARABEL_ARGS`, :data:`DEFAULT_HIGHS_ARGS`.
    """

    name = "qp"
    supports_smoothing = True

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], solver_args: dict[str, Any] | None = None,
                 residual_tol: float = DEFAULT_RESIDUAL_TOL, smoothing: float = 0.0) -> None:
        super().__init__(problem, parameters, variables, solver_args, residual_tol, smoothing)
        self.canon = canonical_qp(problem, parameters, variables, self.name)
        # LPs (no quadratic term, no smoothing) go to HiGHS when it is installed
        lp = self.canon.P_map is None and not self.smoothing
        self.default_solver = "highs" if lp and "highs" in QP_SOLVERS else QP_SOLVERS[0]
        _, rest = pop_dense(self.solver_args)  # validates "dense"
        name, settings = split_solver_args(rest, self.default_solver)
        make_settings(name, settings)  # validate the names now
        self._cones = clarabel_cones(self.canon.dims)
        self.last_reasons: list[str] = []
        self.last_backward_notes: list[str] = []
        self.last_duals = np.zeros((0, self.canon.m))
        #: whether the last solve went through PIQP's dense interface (``solver_args["dense"]``)
        self.last_dense = False

    def dual_values(self, constraint: cp.Constraint) -> np.ndarray:
        """Multipliers ``y`` of one constraint in the last solve, shape (B, size); NaN rows for
        failed members. Sign: the sensitivity ``y = ∂value/∂rhs`` of a constraint ``lhs == rhs`` /
        ``lhs <= rhs`` (the negative of cvxpy's ``dual_value`` for an equality)."""
        return -self.last_duals[:, self.canon.constraint_rows(constraint)]

    def solve_member(self, solver: str, settings: dict[str, Any], p: sp.csc_matrix, q: np.ndarray,
                     a: sp.csc_matrix, b: np.ndarray
                     ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, str]:
        """One solve in the form ``A x + s = b``: ``(x, z, s, status)``, x None if it raised."""
        nz = self.canon.dims.zero
        try:
            if solver == "highs":
                return solve_lp_highs(settings, q, a, b, nz)
            if solver == "clarabel":
                sol = clarabel.DefaultSolver(sp.triu(p, format="csc"), q, a, b, self._cones,
                                             clarabel_settings(settings)).solve()
                return (np.asarray(sol.x), np.asarray(sol.z), np.asarray(sol.s), str(sol.status))
            ps = piqp_solver(settings)
            a_eq, a_in = (sp.csc_matrix(a[:nz]), b[:nz]), (sp.csc_matrix(a[nz:]), b[nz:])
            ps.setup(sp.triu(p, format="csc"), q, *(a_eq if nz else (None, None)),
                     *((a_in[0], None, a_in[1]) if a_in[1].size else (None, None, None)))
            return _piqp_result(ps, ps.solve(), nz)
        except BaseException as exc:  # noqa: BLE001 - a panic in a solver is a member failure
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            return None, np.zeros(0), np.zeros(0), f"raised {exc!r}"

    def solve_member_dense(self, settings: dict[str, Any], p: np.ndarray, q: np.ndarray,
                           a: np.ndarray, b: np.ndarray
                           ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, str]:
        """:meth:`solve_member` by PIQP's dense interface (``p``, ``a`` dense arrays)."""
        nz = self.canon.dims.zero
        try:
            ps = piqp_solver(settings, dense=True)
            a_eq = (np.asfortranarray(a[:nz]), b[:nz]) if nz else (None, None)
            a_in = ((np.asfortranarray(a[nz:]), None, b[nz:]) if b.size > nz
                    else (None, None, None))
            ps.setup(p, q, *a_eq, *a_in)
            return _piqp_result(ps, ps.solve(), nz)
        except BaseException as exc:  # noqa: BLE001 - a panic in a solver is a member failure
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            return None, np.zeros(0), np.zeros(0), f"raised {exc!r}"

    def solve(self, tensors: Sequence[torch.Tensor],
              solver_args: dict[str, Any]) -> BackendOutput:
        args = {**self.solver_args, **solver_args}
        p, q, a = self.canon.data(tensors)
        x, ok = _QPSolve.apply(p, q, a, self, args)
        value = self.canon.value(p, q, torch.nan_to_num(x))
        if self.smoothing:
            value = value + self.canon.sense * 0.5 * self.smoothing * (torch.nan_to_num(x) ** 2).sum(1)
        value = torch.where(ok, value, torch.full_like(value, float("nan")))
        return BackendOutput(self.canon.recover(x), value, ok, list(self.last_reasons))


def _piqp_result(ps: Any, status: Any, nz: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """``(x, z, s, status)`` of a PIQP solve in the form ``A x + s = b``: the equality rows'
    duals ``y`` then the inequalities' ``z_u``, zero slacks on the equalities then ``s_u``."""
    r = ps.result
    z = np.concatenate([np.asarray(r.y).ravel(), np.asarray(r.z_u).ravel()])
    s = np.concatenate([np.zeros(nz), np.asarray(r.s_u).ravel()])
    ok = status == piqp.PIQP_SOLVED
    return np.asarray(r.x).ravel().copy(), z, s, "Solved" if ok else str(status)
