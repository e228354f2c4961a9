"""tbro's typed errors, in one place.

Convention: a bad argument is a ``ValueError`` (or ``TypeError``) whose message starts with the
argument's name ("alpha must be in (0, 1), got 1.0"); a problem cvxpy classifies is cvxpy's own
error (a DPP violation is :class:`cvxpy.error.DPPError`); what is tbro's is a :class:`TbroError`
subclass below.
"""

from __future__ import annotations

from cvxpy.error import DPPError

__all__ = ["DPPError", "NonAffineUncertaintyError", "SolverFailure", "TbroError",
           "UnsupportedProblemError"]


class TbroError(Exception):
    """Base class of tbro's own errors."""


class NonAffineUncertaintyError(TbroError, ValueError):
    """The uncertain parameter occurs in a way the exact counterpart cannot handle."""


class UnsupportedProblemError(TbroError, ValueError):
    """The problem is DPP but outside what a layer backend supports (e.g. exponential cones)."""


class SolverFailure(TbroError, RuntimeError):
    """A backend cannot handle this problem (raised at construction, never for one member)."""
