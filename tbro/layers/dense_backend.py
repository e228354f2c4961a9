"""The batched dense backend: every member of a batch solved at once in torch, CPU or GPU.

The problem is canonicalised once (:class:`~tbro.layers.canonical.CanonicalProblem`, QP form);
per call the parameters are mapped to dense solver data ``(P, q, A, b)`` of
``min ½xᵀPx + qᵀx  s.t.  A x + s = b, s ∈ {0}ᵐᵉ × R₊ᵐⁱ`` by torch operations (so autograd
carries the data's gradient back to the parameters), the whole batch is solved by the
interior-point method of :mod:`tbro.layers.dense_ipm`, and each member's iterate passes the same
residual check as the other backends (scaled primal and dual residuals and complementarity gap
below ``residual_tol``) or comes back NaN with ``ok = False`` and a reason.

Backward: the exact active-set KKT adjoint of :mod:`tbro.layers.qp_backend`, batched. With the
active set ``𝒜`` (the equalities and the inequalities whose dual exceeds their slack; rows
whose dual and slack are within ``AMBIGUOUS_RATIO`` of each other are settled by polishing, on
the CPU, exactly as in the ``qp`` backend: :func:`tbro.layers.qp_backend.settle_active_set`)
one dense solve per member of

    [ P        Aᵀ D ] [u]   [g]
    [ D A    I − D  ] [v] = [0]        D = diag(1 if row ∈ 𝒜 else 0)

(the inactive rows reduce to ``v_i = 0``) gives ``∂L/∂q = −u``, ``∂L/∂P = −½(u xᵀ + x uᵀ)``,
``∂L/∂A = −(z uᵀ + v xᵀ)`` and ``∂L/∂b = v``, exact wherever strict complementarity holds. The
system is regularised by ``diag(δ, −δ)`` and refined against the exact matrix; members whose
system stays singular and inconsistent (a degenerate vertex) are listed in
``DenseBackend.last_backward_notes``.

When to use it: small and medium dense problems in large batches, and any problem on a GPU.
For large sparse problems the ``"qp"`` backend's sparse solvers scale better
(``benchmarks/results/layer_speed_dense.md`` measures both on the project's real layers).
``solver_args``: ``tol`` and ``max_iter`` of the interior-point method, ``reg`` (its δ) and
``chunk`` (members per dense solve; default: as many as fit in about 256 MB).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
import torch
from torch import Tensor

from tbro.layers import qp_backend
from tbro.layers.backend import BackendOutput, LayerBackend
from tbro.layers.canonical import canonical_qp
from tbro.layers.dense_ipm import DEFAULT_MAX_ITER, DEFAULT_TOL, scaled_residuals, solve_qp_batch
from tbro.layers.residuals import DEFAULT_RESIDUAL_TOL

DENSE_SOLVER_ARGS = ("tol", "max_iter", "reg", "chunk")
"""The ``solver_args`` the dense backend takes (anything else is an error naming the key)."""
_CHUNK_BYTES = 256 * 2**20


def _torch_sparse(m: sp.spmatrix) -> Tensor:
    coo = sp.coo_matrix(m)
    idx = torch.from_numpy(np.vstack([coo.row, coo.col]).astype(np.int64))
    return torch.sparse_coo_tensor(idx, torch.from_numpy(coo.data.astype(np.float64)),
                                   coo.shape, check_invariants=False).coalesce()


def _check_args(args: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(args) - set(DENSE_SOLVER_ARGS) - {"residual_tol"})
    if unknown:
        raise ValueError(f"solver_args: the 'dense' backend takes {list(DENSE_SOLVER_ARGS)} "
                         f"(and residual_tol); unknown key(s) {unknown}")
    for key in ("tol", "reg"):
        if key in args and not (isinstance(args[key], int | float) and args[key] > 0):
            raise ValueError(f"solver_args: {key} must be a positive number, got {args[key]!r}")
    for key in ("max_iter", "chunk"):
        if key in args and not (isinstance(args[key], int) and args[key] >= 1):
            raise ValueError(f"solver_args: {key} must be a positive int, got {args[key]!r}")
    return args


def active_sets(P: Tensor, q: Tensor, A: Tensor, b: Tensor, z: Tensor, s: Tensor, nz: int,
                ok: Tensor) -> tuple[Tensor, list[str]]:
    """``(active (B, m), notes)``: the equalities, the inequalities whose dual exceeds their
    slack, and, for a solved member with a row whose dual and slack are within
    ``qp_backend.AMBIGUOUS_RATIO`` of each other, the set polishing settles (on the CPU, the
    ``qp`` backend's :func:`~tbro.layers.qp_backend.settle_active_set`)."""
    B, m, _ = A.shape
    active = torch.ones(B, m, dtype=torch.bool, device=A.device)
    zi = z[:, nz:]
    active[:, nz:] = zi > s
    ratio = qp_backend.AMBIGUOUS_RATIO
    amb = ((zi < ratio * s) & (s < ratio * zi)).any(1) & ok
    notes = []
    for i in torch.nonzero(amb).flatten().tolist():
        ful = torch.cat([s.new_zeros(nz), s[i]])
        act, _, note = qp_backend.settle_active_set(
            *(t.detach().cpu().numpy() for t in (P[i], A[i], b[i], q[i], z[i], ful)),
            nz, m - nz, True)
        active[i] = torch.from_numpy(act).to(active.device)
        if note:
            notes.append(f"member {i}: {note}")
    return active, notes


def _adjoint(P: Tensor, A: Tensor, x: Tensor, z: Tensor, active: Tensor, g: Tensor,
             reg: float = 1e-11, refine: int = 4
             ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The active-set KKT adjoint for a chunk: ``(∂P, ∂q, ∂A, ∂b, relative residual)``."""
    B, m, n = A.shape
    d = active.to(A.dtype)
    K = torch.cat([torch.cat([P, A.transpose(1, 2) * d.unsqueeze(1)], 2),
                   torch.cat([d.unsqueeze(2) * A, torch.diag_embed(1.0 - d)], 2)], 1)
    scale = 1.0 + K.abs().flatten(1).amax(1).view(B, 1)
    diag = torch.cat([torch.ones(B, n, dtype=A.dtype, device=A.device), -d], 1) * reg * scale
    lu = torch.linalg.lu_factor(K + torch.diag_embed(diag))
    rhs = torch.cat([g, g.new_zeros(B, m)], 1).unsqueeze(-1)
    sol = torch.linalg.lu_solve(*lu, rhs)
    for _ in range(refine):
        sol = sol + torch.linalg.lu_solve(*lu, rhs - K @ sol)
    res = (rhs - K @ sol).abs().flatten(1).amax(1) / (1.0 + rhs.abs().flatten(1).amax(1))
    u, v = sol[:, :n, 0], sol[:, n:, 0] * d
    za = z * d
    gP = -0.5 * (u.unsqueeze(2) * x.unsqueeze(1) + x.unsqueeze(2) * u.unsqueeze(1))
    gA = -(za.unsqueeze(2) * u.unsqueeze(1) + v.unsqueeze(2) * x.unsqueeze(1))
    return gP, -u, gA, v, res


class _DenseSolve(torch.autograd.Function):
    """Dense (P, q, A, b) → (x, ok); the backward pass is the batched KKT adjoint."""

    @staticmethod
    def forward(ctx: Any, P: Tensor, q: Tensor, A: Tensor, b: Tensor, backend: DenseBackend,
                args: dict[str, Any]) -> tuple[Tensor, Tensor]:
        nz = backend.canon.dims.zero
        B, m, n = A.shape
        P64, q64, A64, b64 = (t.detach().to(torch.float64) for t in (P, q, A, b))
        if backend.smoothing:
            P64 = P64 + backend.smoothing * torch.eye(n, dtype=P64.dtype, device=P64.device)
        tol_ipm = float(args.get("tol", DEFAULT_TOL))
        max_iter = int(args.get("max_iter", DEFAULT_MAX_ITER))
        reg = float(args.get("reg", 1e-12))
        chunk = int(args.get("chunk", max(1, _CHUNK_BYTES // (8 * (n + m) ** 2))))
        xs, zs, ss, iters = [], [], [], []
        for lo in range(0, B, chunk):
            sl = slice(lo, lo + chunk)
            r = solve_qp_batch(P64[sl], q64[sl], A64[sl, :nz], b64[sl, :nz], A64[sl, nz:],
                               b64[sl, nz:], tol=tol_ipm, max_iter=max_iter, reg=reg)
            xs.append(r.x)
            zs.append(torch.cat([r.y, r.z], 1))
            ss.append(r.s)
            iters.append(r.iterations)
        x, z, s = torch.cat(xs), torch.cat(zs), torch.cat(ss)
        pr, du, gp = scaled_residuals(P64, q64, A64[:, :nz], b64[:, :nz], A64[:, nz:],
                                      b64[:, nz:], x, z[:, :nz], z[:, nz:], s)
        tol = float(args.get("residual_tol", backend.residual_tol))
        res = torch.stack([pr, du, gp], 1)
        ok = torch.isfinite(res).all(1) & (res <= tol).all(1) & torch.isfinite(x).all(1)
        reasons = []
        it = torch.cat(iters)
        for i in torch.nonzero(~ok).flatten().tolist():
            reasons.append(f"member {i}: dense interior point stopped after {int(it[i])} "
                           f"iterations with primal residual {float(pr[i]):.2e}, dual residual "
                           f"{float(du[i]):.2e}, gap {float(gp[i]):.2e} (tol {tol:.1e}; "
                           "infeasible, unbounded or badly scaled)")
        nan = torch.full_like(x, float("nan"))
        x = torch.where(ok.unsqueeze(1), x, nan)
        backend.last_reasons = reasons
        backend.last_duals = torch.where(ok.unsqueeze(1), z, torch.full_like(z, float("nan"))
                                         ).cpu().numpy()
        backend.last_iterations = it.cpu().numpy()
        ctx.save_for_backward(P64, q64, A64, b64, x, z, s, ok)
        ctx.backend, ctx.chunk, ctx.dtype = backend, chunk, q.dtype
        ctx.mark_non_differentiable(ok)
        return x.to(q.dtype), ok

    @staticmethod
    def backward(ctx: Any, gx: Tensor, _gok: Tensor) -> tuple[Any, ...]:
        P, q, A, b, x, z, s, ok = ctx.saved_tensors
        nz = ctx.backend.canon.dims.zero
        g = torch.where(ok.unsqueeze(1), gx.to(torch.float64), torch.zeros_like(x))
        x0 = torch.nan_to_num(x)
        active, notes = active_sets(P, q, A, b, z, s, nz, ok)
        outs: list[list[Tensor]] = [[], [], [], [], []]
        for lo in range(0, x.shape[0], ctx.chunk):
            sl = slice(lo, lo + ctx.chunk)
            for acc, t in zip(outs, _adjoint(P[sl], A[sl], x0[sl], z[sl], active[sl], g[sl]),
                              strict=True):
                acc.append(t)
        gP, gq, gA, gb, res = (torch.cat(t) for t in outs)
        keep = ok & (g != 0).any(1)
        ctx.backend.last_backward_notes = notes + [
            f"member {i}: singular KKT system (residual {float(res[i]):.1e}); the gradient is "
            "that of the regularised system"
            for i in torch.nonzero(keep & (res > 1e-8)).flatten().tolist()]
        k1, k2 = keep.view(-1, 1), keep.view(-1, 1, 1)
        dt = ctx.dtype
        return (torch.where(k2, gP, 0.0).to(dt), torch.where(k1, gq, 0.0).to(dt),
                torch.where(k2, gA, 0.0).to(dt), torch.where(k1, gb, 0.0).to(dt), None, None)


class DenseBackend(LayerBackend):
    """LP/QP problems, the whole batch at once in torch (see the module docstring)."""

    name = "dense"
    supports_smoothing = True

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], solver_args: dict[str, Any] | None = None,
                 residual_tol: float = DEFAULT_RESIDUAL_TOL, smoothing: float = 0.0) -> None:
        super().__init__(problem, parameters, variables, solver_args, residual_tol, smoothing)
        self.canon = canonical_qp(problem, parameters, variables, self.name)
        _check_args(self.solver_args)
        c = self.canon
        self._maps_cpu = {"q": _torch_sparse(c.q_map), "A": _torch_sparse(c.A_map)}
        if c.P_map is not None:
            self._maps_cpu["P"] = _torch_sparse(c.P_map)
        self._maps: dict[tuple[str, str], Tensor] = {}
        n, m = c.n, c.m
        self._a_flat = torch.from_numpy((c.A_rows * n + c.A_cols).astype(np.int64))
        self._b_idx = torch.from_numpy(np.asarray(c.b_rows, dtype=np.int64))
        self._p_flat = (torch.from_numpy((c.P_rows * n + c.P_cols).astype(np.int64))
                        if c.P_map is not None else None)
        self.last_reasons: list[str] = []
        self.last_backward_notes: list[str] = []
        self.last_duals = np.zeros((0, m))
        self.last_iterations = np.zeros(0, dtype=np.int64)

    def _map(self, key: str, device: torch.device) -> Tensor:
        k = (key, str(device))
        if k not in self._maps:
            self._maps[k] = self._maps_cpu[key].to(device)
        return self._maps[k]

    def dense_data(self, tensors: Sequence[Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor,
                                                              Tensor]:
        """Dense solver data ``(P (B,n,n), q (B,n), d (B,), A (B,m,n), b (B,m))`` in float64,
        differentiable in the parameter tensors."""
        c = self.canon
        th = c.theta([t.to(torch.float64) for t in tensors])
        dev = th.device
        B, n, m = th.shape[1], c.n, c.m
        qd = torch.sparse.mm(self._map("q", dev), th).T
        av = torch.sparse.mm(self._map("A", dev), th).T
        nA = len(c.A_rows)
        A = th.new_zeros(B, m * n).index_add(1, self._a_flat.to(dev), -av[:, :nA]).view(B, m, n)
        b = th.new_zeros(B, m).index_add(1, self._b_idx.to(dev), av[:, nA:])
        if "P" in self._maps_cpu:
            pv = torch.sparse.mm(self._map("P", dev), th).T
            P = th.new_zeros(B, n * n).index_add(1, self._p_flat.to(dev), pv).view(B, n, n)
        else:
            P = th.new_zeros(B, n, n)
        return P, qd[:, :-1], qd[:, -1], A, b

    def dual_values(self, constraint: cp.Constraint) -> np.ndarray:
        """Multipliers of one constraint in the last solve, (B, size), NaN rows for failed
        members; the sign convention of :meth:`tbro.layers.QPBackend.dual_values`."""
        return -self.last_duals[:, self.canon.constraint_rows(constraint)]

    def solve(self, tensors: Sequence[Tensor], solver_args: dict[str, Any]) -> BackendOutput:
        args = _check_args({**self.solver_args, **solver_args})
        P, q, d, A, b = self.dense_data(tensors)
        x, ok = _DenseSolve.apply(P, q, A, b, self, args)
        x0 = torch.nan_to_num(x)
        value = 0.5 * (x0 * (P @ x0.unsqueeze(-1)).squeeze(-1)).sum(1) + (q * x0).sum(1) + d
        if self.smoothing:
            value = value + 0.5 * self.smoothing * (x0 ** 2).sum(1)
        value = self.canon.sense * value
        value = torch.where(ok, value, torch.full_like(value, float("nan")))
        dtype = tensors[0].dtype
        sol = tuple(v.to(dtype) for v in self.canon.recover(x.to(dtype)))
        return BackendOutput(sol, value.to(dtype), ok, list(self.last_reasons))
