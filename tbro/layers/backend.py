"""Solver backends of :class:`tbro.RobustLayer`: the contract, the registry, the reference backend.

A backend turns one fixed DPP cvxpy problem into a batched, differentiable map
``parameter tensors (each (B, *shape)) -> BackendOutput(solution, value, ok, reasons)``.
Members whose solve fails, or whose returned iterate does not pass the residual check
(:mod:`tbro.layers.residuals`), come back as NaN with ``ok = False`` and a reason; they never
abort the batch. Backends:

- ``"qp"`` (:mod:`tbro.layers.qp_backend`): LP/QP problems; Clarabel in QP form with an exact
  active-set KKT adjoint. The default for every LP/QP.
- ``"conic"`` (:mod:`tbro.layers.conic_backend`): any zero / non-negative / SOC problem; diffcp
  with its exact dense adjoint. The default when the problem has second-order cones.
- ``"cvxpylayers"``: the independent reference (cvxpylayers → diffcp, ``mode="dense"`` unless asked
  otherwise), used in tests and benchmarks; its check covers primal feasibility only, because
  cvxpylayers does not return dual variables.

A new backend (e.g. a batched dense GPU solver) subclasses :class:`LayerBackend` and registers in
:data:`BACKENDS`.
"""

from __future__ import annotations

import abc
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import diffcp
import numpy as np
import torch

from tbro.errors import SolverFailure  # noqa: E402  (re-exported: tbro.layers.SolverFailure)
from tbro.layers.residuals import DEFAULT_RESIDUAL_TOL


@dataclass
class BackendOutput:
    """What a backend returns for a batch: solutions (B, *shape), values (B,), ok (B,), reasons."""

    solution: tuple[torch.Tensor, ...]
    value: torch.Tensor
    ok: torch.Tensor
    reasons: list[str]


class LayerBackend(abc.ABC):
    """Batched differentiable solver for one fixed parametrised problem."""

    name: str = "backend"
    #: whether the backend implements ``smoothing`` (½ρ‖x‖² added to the objective)
    supports_smoothing: bool = False

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], solver_args: dict[str, Any] | None = None,
                 residual_tol: float = DEFAULT_RESIDUAL_TOL, smoothing: float = 0.0) -> None:
        if not (residual_tol > 0 and np.isfinite(residual_tol)):
            raise ValueError(f"residual_tol must be a positive finite number, got {residual_tol}")
        if smoothing < 0 or not np.isfinite(smoothing):
            raise ValueError(f"smoothing must be a finite number >= 0, got {smoothing}")
        if smoothing and not self.supports_smoothing:
            raise ValueError("smoothing is a QP-backend option (backend='qp')")
        self.smoothing = float(smoothing)
        self.problem = problem
        self.parameters = list(parameters)
        self.variables = list(variables)
        self.solver_args = dict(solver_args or {})
        self.residual_tol = float(residual_tol)

    @abc.abstractmethod
    def solve(self, tensors: Sequence[torch.Tensor],
              solver_args: dict[str, Any]) -> BackendOutput:
        """Solve the batch; every tensor has a leading batch dimension. Never raise per member."""


# SCS at tight tolerance, differentiated by diffcp's exact dense adjoint (never LSQR by default)
CVXPYLAYERS_DEFAULT_ARGS: dict[str, Any] = {"solve_method": "SCS", "eps_abs": 1e-9, "eps_rel": 1e-9,
                                            "max_iters": 100000, "mode": "dense"}
_SOLVER_ERRORS = (diffcp.SolverError, cp.error.SolverError, ArithmeticError, RuntimeError)


class CvxpyLayersBackend(LayerBackend):
    """The reference backend: cvxpylayers (diffcp's implicit differentiation of the cone program).

    The optimal value is returned through an epigraph variable. cvxpylayers returns no dual
    variables, so ``ok`` checks that the solver did not fail, that the returned point satisfies
    every constraint to ``residual_tol`` (relative), and that its objective agrees to
    ``residual_tol`` (relative) with an independent, residual-certified solve of the same member
    (the ``"qp"`` or ``"conic"`` backend, without gradients).
    """

    name = "cvxpylayers"

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], solver_args: dict[str, Any] | None = None,
                 residual_tol: float = DEFAULT_RESIDUAL_TOL, smoothing: float = 0.0) -> None:
        super().__init__(problem, parameters, variables, solver_args, residual_tol, smoothing)
        from cvxpylayers.torch import CvxpyLayer

        self._tau = cp.Variable(name="epigraph_value")
        f = problem.objective.expr
        if isinstance(problem.objective, cp.Minimize):
            self.epi = cp.Problem(cp.Minimize(self._tau), [*problem.constraints, f <= self._tau])
        else:
            self.epi = cp.Problem(cp.Maximize(self._tau), [*problem.constraints, f >= self._tau])
        requested = {v.id for v in self.variables}
        self._others = [v for v in self.epi.variables() if v.id not in requested
                        and v.id != self._tau.id]
        self.layer = CvxpyLayer(self.epi, parameters=self.parameters,
                                variables=[*self.variables, *self._others, self._tau])
        self._certifier: LayerBackend | None = None

    def _certify(self, tensors: Sequence[torch.Tensor]) -> BackendOutput:
        if self._certifier is None:
            self._certifier = make_auto_backend(self.problem, self.parameters, self.variables,
                                                {}, self.residual_tol)
        with torch.no_grad():
            return self._certifier.solve([t.detach() for t in tensors], {})

    def _primal_violation(self, values: list[np.ndarray], member: int) -> float:
        for p, v in zip(self.parameters, self._param_values, strict=True):
            p.value = v[member]
        worst = 0.0
        for var, v in zip([*self.variables, *self._others, self._tau], values, strict=True):
            val = np.asarray(v[member], dtype=float).reshape(var.shape)
            proj = np.asarray(var.project(val), dtype=float)  # nonneg=True etc. hold exactly
            worst = max(worst, float(np.abs(val - proj).max(initial=0.0))
                        / (1.0 + float(np.abs(val).max(initial=0.0))))
            var.value = proj
        for c in self.epi.constraints:
            viol = np.asarray(c.violation(), dtype=float)
            scale = 1.0 + max(float(np.abs(np.asarray(a.value, dtype=float)).max())
                              for a in c.args)
            worst = max(worst, float(viol.max()) / scale if viol.size else 0.0)
        return worst

    def solve(self, tensors: Sequence[torch.Tensor],
              solver_args: dict[str, Any]) -> BackendOutput:
        args = {**CVXPYLAYERS_DEFAULT_ARGS, **self.solver_args, **solver_args}
        tol = args.pop("residual_tol", self.residual_tol)
        if args.get("solve_method", "SCS") != "SCS":
            for k in ("eps_abs", "eps_rel", "max_iters"):
                if k not in {**self.solver_args, **solver_args}:
                    args.pop(k, None)
        bsz = tensors[0].shape[0]
        outs, reasons = self._solve_rows(tensors, args, bsz)
        ok = torch.ones(bsz, dtype=torch.bool)
        self._param_values = [t.detach().cpu().numpy() for t in tensors]
        vals = [o.detach().cpu().numpy() for o in outs]
        for i in range(bsz):
            if not all(np.all(np.isfinite(v[i])) for v in vals):
                ok[i] = False
                if not any(r.startswith(f"member {i}:") for r in reasons):
                    reasons.append(f"member {i}: non-finite solution")
                continue
            viol = self._primal_violation(vals, i)
            if viol > tol:
                ok[i] = False
                reasons.append(f"member {i}: primal residual {viol:.2e} > tol {tol:.1e}")
        if bool(ok.any()):
            cert = self._certify(tensors)
            v = outs[-1].detach()
            for i in torch.nonzero(ok).flatten().tolist():
                if not bool(cert.ok[i]):
                    ok[i] = False
                    reasons.append(f"member {i}: no certified reference solve to compare with")
                    continue
                gap = abs(float(v[i]) - float(cert.value[i])) / (1.0 + abs(float(cert.value[i])))
                if gap > tol:
                    ok[i] = False
                    reasons.append(f"member {i}: objective {float(v[i]):.6g} differs from the "
                                   f"certified optimum {float(cert.value[i]):.6g} (rel {gap:.1e} "
                                   f"> tol {tol:.1e})")
        k = len(self.variables)
        nanmask = (~ok).view(-1, 1)
        sol = tuple(torch.where(nanmask.view(-1, *([1] * (o.ndim - 1))), torch.nan, o)
                    for o in outs[:k])
        value = torch.where(ok, outs[-1], torch.nan)
        return BackendOutput(sol, value, ok, reasons)

    def _call(self, tensors: Sequence[torch.Tensor], args: dict[str, Any]) -> tuple[torch.Tensor, ...]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            if any(t.requires_grad for t in tensors) and torch.is_grad_enabled():
                return tuple(self.layer(*tensors, solver_args=dict(args)))
            a = dict(args)
            a.pop("mode", None)  # derivative-only options; the solve-only path rejects them
            a.pop("n_jobs_backward", None)
            with torch.no_grad():
                return tuple(self.layer(*tensors, solver_args=a))

    def _solve_rows(self, tensors: Sequence[torch.Tensor], args: dict[str, Any], bsz: int
                    ) -> tuple[tuple[torch.Tensor, ...], list[str]]:
        try:
            return self._call(tensors, args), []
        except _SOLVER_ERRORS as exc:  # retry member by member, NaN for the failed ones
            first = exc
        rows: list[tuple[torch.Tensor, ...] | None] = []
        reasons: list[str] = []
        for i in range(bsz):
            try:
                rows.append(self._call([t[i : i + 1] for t in tensors], args))
            except _SOLVER_ERRORS as exc:
                rows.append(None)
                reasons.append(f"member {i}: {exc}")
        good = [r for r in rows if r is not None]
        dtype = tensors[0].dtype
        shapes = [(1, *v.shape) for v in [*self.variables, *self._others, self._tau]]
        nan = tuple(torch.full(s, float("nan"), dtype=dtype) for s in shapes)
        if not good:
            reasons.append(f"batch error: {first}")
        full = [r if r is not None else nan for r in rows]
        return tuple(torch.cat([r[j] for r in full], 0) for j in range(len(shapes))), reasons


BACKENDS: dict[str, type[LayerBackend]] = {"cvxpylayers": CvxpyLayersBackend}
"""Registered backends by name; :mod:`tbro.layers` adds ``"qp"`` and ``"conic"``."""


def make_auto_backend(problem: cp.Problem, parameters: Sequence[cp.Parameter],
                      variables: Sequence[cp.Variable], solver_args: dict[str, Any],
                      residual_tol: float = DEFAULT_RESIDUAL_TOL,
                      smoothing: float = 0.0) -> LayerBackend:
    """``"qp"`` for an LP/QP, else ``"conic"`` (the QP backend refuses second-order cones)."""
    try:
        return BACKENDS["qp"](problem, parameters, variables, solver_args,
                              residual_tol=residual_tol, smoothing=smoothing)
    except SolverFailure:
        return BACKENDS["conic"](problem, parameters, variables, solver_args,
                                 residual_tol=residual_tol, smoothing=smoothing)


def register_backend(name: str, cls: type[LayerBackend]) -> None:
    """Register a backend class under ``name`` (usable as ``RobustLayer(..., backend=name)``)."""
    if not (isinstance(cls, type) and issubclass(cls, LayerBackend)):
        raise TypeError(f"backend must be a LayerBackend subclass, got {cls!r}")
    BACKENDS[name] = cls
