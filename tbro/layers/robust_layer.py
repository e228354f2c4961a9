"""``RobustLayer``: a (robust) convex problem as a batched torch module with implicit gradients."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import torch
from torch import nn

from tbro.errors import DPPError, UnsupportedProblemError
from tbro.layers.backend import BACKENDS, LayerBackend, SolverFailure, make_auto_backend
from tbro.layers.residuals import DEFAULT_RESIDUAL_TOL


@dataclass
class LayerResult:
    """Output of a :class:`RobustLayer` call.

    ``solution`` holds one tensor per requested variable, ``value`` the optimal objective values
    and ``ok`` a boolean mask; members whose solve failed have NaN rows and ``ok = False``.
    """

    solution: tuple[torch.Tensor, ...]
    value: torch.Tensor
    ok: torch.Tensor

    def __iter__(self):
        return iter(self.solution)

    def __getitem__(self, i: int) -> torch.Tensor:
        return self.solution[i]


class RobustLayer(nn.Module):
    """Differentiable solution map of a DPP cvxpy problem (typically a robust counterpart).

    Batching follows cvxpylayers: each input tensor has the parameter's shape, optionally with a
    leading batch dimension; unbatched inputs are broadcast. Outputs carry the batch dimension
    iff some input did. Solver arguments set here are defaults; a call may override them.

    ``backend="auto"`` picks ``"qp"`` (HiGHS for LPs, PIQP for QPs, Clarabel as the retry; exact
    KKT adjoint) for LP/QP problems and
    ``"conic"`` (diffcp, exact dense adjoint) when the problem has second-order cones;
    ``"cvxpylayers"`` is the reference. Every member's solve is checked (primal and dual
    residuals, duality gap, relative to ``residual_tol``); a failed or inaccurate member is NaN with
    ``ok = False``. ``smoothing`` (QP backend only) adds ``½ρ‖x‖²`` to make LP solutions smooth.
    """

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], backend: str | type[LayerBackend] = "auto",
                 solver_args: dict[str, Any] | None = None,
                 residual_tol: float = DEFAULT_RESIDUAL_TOL, smoothing: float = 0.0) -> None:
        super().__init__()
        if not isinstance(problem, cp.Problem):
            raise TypeError(f"problem must be a cvxpy Problem, got {type(problem).__name__}")
        if not problem.is_dcp(dpp=True):
            raise DPPError("problem must be DPP (problem.is_dcp(dpp=True) is False): each "
                             "parameter may multiply a variable at most once and enter affinely")
        params = list(parameters)
        pids = {p.id for p in problem.parameters()}
        for p in params:
            if not isinstance(p, cp.Parameter):
                raise TypeError(f"parameters must be cvxpy Parameters, got {type(p).__name__}")
            if p.id not in pids:
                raise ValueError(f"parameter '{p.name()}' does not appear in problem")
        missing = [p.name() for p in problem.parameters() if p.id not in {q.id for q in params}]
        if missing:
            raise ValueError(f"problem parameters {missing} are not listed in parameters")
        vids = {v.id for v in problem.variables()}
        for v in variables:
            if not isinstance(v, cp.Variable) or v.id not in vids:
                raise ValueError(f"variables must be cvxpy Variables of problem, got {v!r}")
        self.problem = problem
        self.parameters_ = params
        self.variables_ = list(variables)
        self.solver_args = dict(solver_args or {})
        if isinstance(backend, str) and backend != "auto" and backend not in BACKENDS:
            raise ValueError(f"backend must be 'auto' or one of {sorted(BACKENDS)}, got {backend!r}")
        try:
            if backend == "auto":
                self.backend = make_auto_backend(problem, params, self.variables_,
                                                 self.solver_args, residual_tol, smoothing)
            else:
                backend_cls = BACKENDS[backend] if isinstance(backend, str) else backend
                self.backend = backend_cls(problem, params, self.variables_, self.solver_args,
                                           residual_tol=residual_tol, smoothing=smoothing)
        except SolverFailure as exc:  # this backend cannot take this problem
            raise UnsupportedProblemError(str(exc)) from exc
        self.last_failures: list[str] = []
        """Why each member of the last call failed (one reason per failed member)."""
        self._last_unbatched = False

    @classmethod
    def from_robust(cls, rp: Any, variables: Sequence[cp.Variable], **kw: Any) -> RobustLayer:
        """Build the layer of a :class:`tbro.RobustProblem` with its parameters in order."""
        return cls(rp.problem, rp.parameters, variables, **kw)

    @property
    def parameter_names(self) -> list[str]:
        """Names of the cvxpy parameters, in the order the layer takes their tensors."""
        return [p.name() for p in self.parameters_]

    def _prepare(self, tensors: Sequence[torch.Tensor]) -> tuple[list[torch.Tensor], int | None]:
        if len(tensors) != len(self.parameters_):
            raise ValueError(f"RobustLayer expects {len(self.parameters_)} tensors "
                             f"({', '.join(self.parameter_names)}), got {len(tensors)}")
        batch: int | None = None
        dtype = None
        out = []
        for p, t in zip(self.parameters_, tensors, strict=True):
            if not isinstance(t, torch.Tensor):
                t = torch.as_tensor(t, dtype=torch.float64)
            dtype = dtype or (t.dtype if t.is_floating_point() else torch.float64)
            if tuple(t.shape) == p.shape:
                pass
            elif t.ndim == len(p.shape) + 1 and tuple(t.shape[1:]) == p.shape:
                if batch is not None and t.shape[0] != batch:
                    raise ValueError(f"{p.name()} has batch size {t.shape[0]}, but an earlier "
                                     f"parameter has batch size {batch}")
                batch = t.shape[0]
            else:
                raise ValueError(f"{p.name()} must have shape {p.shape} or (B, *{p.shape}), got "
                                 f"{tuple(t.shape)}")
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"{p.name()} contains NaN or inf values")
            if p.is_nonneg() and bool((t < 0).any()):
                raise ValueError(f"{p.name()} must be non-negative, got min {float(t.min()):.3g}")
            out.append(t)
        b = batch or 1
        out = [t.to(dtype).unsqueeze(0).expand(b, *p.shape) if tuple(t.shape) == p.shape
               else t.to(dtype) for p, t in zip(self.parameters_, out, strict=True)]
        return out, batch

    def dual_values(self, constraint: cp.Constraint) -> torch.Tensor:
        """Multipliers of ``constraint`` in the last forward call, (B, size) (no gradient).

        Available with the ``"qp"`` backend; unbatched calls give shape (size,).
        """
        if not hasattr(self.backend, "dual_values"):
            raise UnsupportedProblemError(f"the {self.backend.name!r} backend returns no duals; "
                                          "use backend='qp'")
        y = torch.from_numpy(self.backend.dual_values(constraint).copy())
        return y[0] if self._last_unbatched else y

    @property
    def backend_name(self) -> str:
        """The backend that ``backend="auto"`` (or the caller) chose: qp, conic or cvxpylayers."""
        return self.backend.name

    def forward(self, *tensors: torch.Tensor,
                solver_args: dict[str, Any] | None = None) -> LayerResult:
        """Solve for every batch member; failed members come back NaN with ``ok = False``.

        The reasons of the failed members are in :attr:`last_failures`.
        """
        batched, batch = self._prepare(tensors)
        out = self.backend.solve(batched, dict(solver_args or {}))
        self.last_failures = list(out.reasons)
        self._last_unbatched = batch is None
        solution, value, ok = list(out.solution), out.value, out.ok
        if batch is None:
            solution = [s[0] for s in solution]
            value, ok = value[0], ok[0]
        return LayerResult(tuple(solution), value, ok)
