"""Solver backends of :class:`tbro.RobustLayer`.

A backend turns a DPP cvxpy problem into a batched, differentiable map
``parameter tensors (each with leading batch dim B) -> variable tensors (B, *shape)``.
It may raise on failure; the layer then re-solves members one by one and marks the failed ones.
New backends (e.g. a fast dense LP/QP solver) subclass :class:`LayerBackend` and register in
:data:`BACKENDS`.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any

import cvxpy as cp
import torch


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

        self.layer = CvxpyLayer(problem, parameters=self.parameters, variables=self.variables,
                                solver_args=self.solver_args)

    def solve(self, tensors: Sequence[torch.Tensor],
              solver_args: dict[str, Any]) -> tuple[torch.Tensor, ...]:
        args = {**self.solver_args, **solver_args}
        if any(t.requires_grad for t in tensors) and torch.is_grad_enabled():
            return tuple(self.layer(*tensors, solver_args=args))
        with torch.no_grad():
            return tuple(self.layer(*tensors, solver_args=args))


BACKENDS: dict[str, type[LayerBackend]] = {"cvxpylayers": CvxpyLayersBackend}
