"""Solver backends of :class:`tbro.RobustLayer`.

A backend turns a DPP cvxpy problem into a batched, differentiable map
``parameter tensors (each with leading batch dim B) -> variable tensors (B, *shape)``.
It may raise on failure; the layer then re-solves members one by one and marks the failed ones.
New backends (e.g. a fast dense LP/QP solver) subclass :class:`LayerBackend` and register in
:data:`BACKENDS`.
"""

from __future__ import annotations

import abc
import warnings
from collections.abc import Sequence
from typing import Any

import cvxpy as cp
import torch

# SCS (through diffcp) reports infeasibility as an error, which the layer turns into a per-member
# NaN + mask; diffcp's Clarabel path can return an infeasible member's iterate silently.
# The tolerances are SCS's own keys and apply only while the solve method is SCS.
DEFAULT_SOLVER_ARGS: dict[str, Any] = {"solve_method": "SCS", "eps_abs": 1e-7, "eps_rel": 1e-7,
                                       "max_iters": 50000}
SCS_ONLY_KEYS = ("eps_abs", "eps_rel", "max_iters")


def merge_solver_args(*layers: dict[str, Any] | None) -> dict[str, Any]:
    """Merge solver arguments left to right; SCS defaults are dropped for another solve method."""
    out: dict[str, Any] = {}
    explicit: set[str] = set()
    for i, layer in enumerate(layers):
        if layer:
            out.update(layer)
            if i > 0:
                explicit |= set(layer)
    if out.get("solve_method", "SCS") != "SCS":
        for k in SCS_ONLY_KEYS:
            if k not in explicit:
                out.pop(k, None)
    return out


class LayerBackend(abc.ABC):
    """Batched differentiable solver for one fixed parametrised problem."""

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], solver_args: dict[str, Any]) -> None:
        self.problem = problem
        self.parameters = list(parameters)
        self.variables = list(variables)
        self.solver_args = dict(solver_args)

    @abc.abstractmethod
    def solve(self, tensors: Sequence[torch.Tensor],
              solver_args: dict[str, Any]) -> tuple[torch.Tensor, ...]:
        """Solve the batch; every tensor has a leading batch dimension. Raise on failure."""


class CvxpyLayersBackend(LayerBackend):
    """The reference backend: cvxpylayers (diffcp, implicit differentiation of the cone program)."""

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], solver_args: dict[str, Any]) -> None:
        super().__init__(problem, parameters, variables, solver_args)
        from cvxpylayers.torch import CvxpyLayer

        # solver arguments are merged here and passed on every call (see merge_solver_args)
        self.layer = CvxpyLayer(problem, parameters=self.parameters, variables=self.variables)

    def solve(self, tensors: Sequence[torch.Tensor],
              solver_args: dict[str, Any]) -> tuple[torch.Tensor, ...]:
        args = merge_solver_args(self.solver_args, solver_args)
        with warnings.catch_warnings():
            # cvxpylayers' numpy-2 copy= deprecation floods stderr once per batch member
            warnings.simplefilter("ignore", DeprecationWarning)
            if any(t.requires_grad for t in tensors) and torch.is_grad_enabled():
                return tuple(self.layer(*tensors, solver_args=args))
            args.pop("mode", None)  # a derivative-only option; the solve-only path rejects it
            with torch.no_grad():
                return tuple(self.layer(*tensors, solver_args=args))


BACKENDS: dict[str, type[LayerBackend]] = {"cvxpylayers": CvxpyLayersBackend}
