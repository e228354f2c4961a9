"""The conic backend (second-order cones, e.g. ellipsoid sets): diffcp with its exact dense adjoint.

The problem is canonicalised once in pure conic form (``min cᵀx s.t. A x + s = b, s ∈ K``,
quadratic objectives as SOC rows) and each member is solved by diffcp (Clarabel by default, SCS
on request) and differentiated with ``mode="dense"``: one dense factorisation of the derivative of
the homogeneous self-dual embedding's residual map, exact up to solver accuracy. diffcp's default
LSQR adjoint is never used: on the storage PICNN layer it gave a relative gradient error of 3.1.
``ok`` is residual-checked like every backend (:mod:`tbro.layers.residuals`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cvxpy as cp
import diffcp
import numpy as np
import scipy.sparse as sp
import torch
from cvxpy.reductions.solvers.conic_solvers.scs_conif import dims_to_solver_dict

from tbro.layers.backend import BackendOutput, LayerBackend
from tbro.layers.canonical import CanonicalProblem
from tbro.layers.residuals import DEFAULT_RESIDUAL_TOL, residuals

DEFAULT_CONIC_ARGS: dict[str, Any] = {"solve_method": "Clarabel", "tol_gap_abs": 1e-10,
                                      "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 200}
_SCS_DEFAULTS: dict[str, Any] = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 100000}


class _ConicSolve(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, q: torch.Tensor, a_vals: torch.Tensor, backend: ConicBackend,
                args: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        canon = backend.canon
        bsz = q.shape[0]
        qv, av = q.detach().cpu().numpy(), a_vals.detach().cpu().numpy()
        xs = np.full((bsz, canon.n), np.nan)
        tol = args.pop("residual_tol", backend.residual_tol)
        method = args.get("solve_method", "Clarabel")
        if method == "SCS":
            args = {**_SCS_DEFAULTS, **{k: v for k, v in args.items() if k not in
                                        ("tol_gap_abs", "tol_gap_rel", "tol_feas", "max_iter")}}
        args.pop("mode", None)
        cone_dict = dims_to_solver_dict(backend._cvx_dims)
        adjoints: list[Any] = []
        reasons: list[str] = []
        zero_p = sp.csc_matrix((canon.n, canon.n))
        for i in range(bsz):
            _, a, b = canon.matrices(None, av[i])
            c = qv[i, :-1]
            try:
                x, y, s, _, adj = diffcp.solve_and_derivative(a.copy(), b, c, cone_dict,
                                                              mode="dense", **args)
            except (diffcp.SolverError, ArithmeticError, ValueError, RuntimeError) as exc:
                adjoints.append(None)
                reasons.append(f"member {i}: diffcp ({method}) failed: {exc}")
                continue
            why = residuals(zero_p, c, a, b, canon.dims, np.asarray(x), np.asarray(y)).failure(tol)
            if why is not None:
                adjoints.append(None)
                reasons.append(f"member {i}: {method}: {why}")
                continue
            xs[i] = x
            adjoints.append((adj, len(y)))
        ctx.adjoints, ctx.canon = adjoints, canon
        backend.last_reasons = reasons
        ok = torch.tensor([a is not None for a in adjoints], dtype=torch.bool)
        ctx.mark_non_differentiable(ok)
        return torch.from_numpy(xs).to(q), ok

    @staticmethod
    def backward(ctx: Any, gx: torch.Tensor, _gok: torch.Tensor) -> tuple[Any, ...]:
        canon: CanonicalProblem = ctx.canon
        g = gx.detach().cpu().numpy()
        bsz = g.shape[0]
        gq = np.zeros((bsz, canon.n + 1))
        ga = np.zeros((bsz, len(canon.A_indices)))
        for i, mem in enumerate(ctx.adjoints):
            if mem is None or not np.any(g[i]):
                continue
            adj, m = mem
            da, db, dc = adj(g[i], np.zeros(m), np.zeros(m))
            gq[i, :-1] = dc
            ga[i] = canon.a_value_grad(da, np.asarray(db))
        return torch.from_numpy(gq).to(gx), torch.from_numpy(ga).to(gx), None, None


class ConicBackend(LayerBackend):
    """Any zero / non-negative / SOC problem: diffcp (Clarabel or SCS) with the exact dense adjoint.

    ``solver_args``: ``solve_method`` ("Clarabel" or "SCS"), that solver's settings, and
    ``residual_tol``.
    """

    name = "conic"

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], solver_args: dict[str, Any] | None = None,
                 residual_tol: float = DEFAULT_RESIDUAL_TOL, smoothing: float = 0.0) -> None:
        super().__init__(problem, parameters, variables, solver_args, residual_tol, smoothing)
        self.canon = CanonicalProblem(problem, parameters, variables, quad_obj=False)
        data, _, _ = problem.get_problem_data(solver=cp.SCS, solver_opts={"use_quad_obj": False})
        self._cvx_dims = data["dims"]
        method = self.solver_args.get("solve_method", "Clarabel")
        if method not in ("Clarabel", "SCS"):
            raise ValueError(f"solver_args: solve_method must be 'Clarabel' or 'SCS', got {method!r}")
        if self.solver_args.get("mode", "dense") != "dense":
            raise ValueError("solver_args: the conic backend differentiates with mode='dense' only "
                             "(diffcp's LSQR adjoint was measured wrong on real problems)")
        self.last_reasons: list[str] = []

    def solve(self, tensors: Sequence[torch.Tensor],
              solver_args: dict[str, Any]) -> BackendOutput:
        args = {**DEFAULT_CONIC_ARGS, **self.solver_args, **solver_args}
        _, q, a = self.canon.data(tensors)
        x, ok = _ConicSolve.apply(q, a, self, args)
        value = self.canon.value(None, q, torch.nan_to_num(x))
        value = torch.where(ok, value, torch.full_like(value, float("nan")))
        return BackendOutput(self.canon.recover(x), value, ok, list(self.last_reasons))
