"""The robust decision task of a domain: nominal problem + predicted set -> cached robust layer.

A supervised domain declares its *nominal* problem (a cvxpy problem, the uncertain parameter and
the variables it returns) and a task loss; the core does the wiring. :class:`RobustTask` maps a
predicted set from the predictor's units to the problem's (``target_map``), intersects it with
known data bounds where the set family needs them, builds the robust counterpart and one
:class:`tbro.RobustLayer` per set structure (cached by :meth:`UncertaintySet.signature`), and
solves batches. It is the two-method object (``decide``, ``task_loss``) the trainers use.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import torch

from tbro.data import AffineMap
from tbro.layers import LayerResult, RobustLayer
from tbro.robust import robust_counterpart
from tbro.sets import UncertaintySet


@dataclass
class NominalProblem:
    """A nominal (certain-data) problem: ``problem`` with the cvxpy ``uncertain`` parameter the
    sets describe, and the ``variables`` whose values a decision returns (in this order).

    ``bounds`` = ``(lower, upper)``: known bounds of the uncertain data in the problem's units,
    intersected with set families that need them to stay compact (PICNN sets).
    """

    problem: cp.Problem
    uncertain: cp.Parameter
    variables: Sequence[cp.Variable]
    bounds: tuple[Any, Any] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.problem, cp.Problem):
            raise TypeError(f"problem must be a cvxpy Problem, got {type(self.problem).__name__}")
        if not isinstance(self.uncertain, cp.Parameter):
            raise TypeError(f"uncertain must be a cvxpy Parameter, got "
                            f"{type(self.uncertain).__name__}")
        if self.uncertain.id not in {p.id for p in self.problem.parameters()}:
            raise ValueError(f"uncertain: parameter '{self.uncertain.name()}' does not appear in "
                             "problem")
        self.variables = list(self.variables)
        if not self.variables:
            raise ValueError("variables must name at least one variable of problem")
        if self.bounds is not None and len(self.bounds) != 2:
            raise ValueError(f"bounds must be (lower, upper), got {self.bounds!r}")


@dataclass
class _Entry:
    set: UncertaintySet
    layer: RobustLayer
    nominal: NominalProblem = field(repr=False)


class RobustTask:
    """Decide robustly over predicted sets and score decisions; one layer per set structure.

    ``nominal``: a callable returning a *fresh* :class:`NominalProblem` (called once per set
    structure, so each layer owns its problem). ``loss(y, result, x)``: realised cost (B,) of a
    decision under the true data ``y`` in the predictor's units. ``target_map``: predictor units ->
    problem units (``None``: the same units). ``objective(result)``: the optimal value of the
    decision problem in the task loss's units (default ``result.value``) — for a robust decision
    the worst case over the set, the NeuRO paper's reported metric. ``metrics(y, result, x)``:
    optional per-member figures of a decision beyond its loss (a dict of (B,) tensors, e.g. a
    domain's constraint violations in a validating simulator), averaged into every evaluation and
    kept per member for paired statistics. ``layer_options``: passed to :class:`RobustLayer`.
    """

    def __init__(self, nominal: Callable[[], NominalProblem],
                 loss: Callable[[torch.Tensor, LayerResult, torch.Tensor], torch.Tensor],
                 target_map: AffineMap | None = None,
                 objective: Callable[[LayerResult], torch.Tensor] | None = None,
                 metrics: Callable[[torch.Tensor, LayerResult, torch.Tensor],
                                   dict[str, torch.Tensor]] | None = None,
                 **layer_options: Any) -> None:
        if not callable(nominal) or not callable(loss):
            raise TypeError("nominal and loss must be callables")
        self._nominal, self._loss = nominal, loss
        self._objective = objective
        self._metrics = metrics
        self.target_map = target_map
        self.layer_options = layer_options
        self._cache: dict[tuple, _Entry] = {}
        self._point: tuple[RobustLayer, NominalProblem] | None = None

    # ------------------------------------------------------------------ structure
    def _entry(self, uset: UncertaintySet) -> _Entry:
        if not isinstance(uset, UncertaintySet):
            raise TypeError(f"uset must be a tbro UncertaintySet, got {type(uset).__name__}")
        key = uset.signature()
        if key not in self._cache:
            nominal = self._nominal()
            if not isinstance(nominal, NominalProblem):
                raise TypeError(f"nominal() must return a NominalProblem, got "
                                f"{type(nominal).__name__}")
            if nominal.uncertain.size != uset.n:
                raise ValueError(f"uset has dimension {uset.n} but the uncertain parameter "
                                 f"'{nominal.uncertain.name()}' has {nominal.uncertain.size}")
            m = self.target_map
            pset = uset.image() if m is None else uset.image(m.shift.numpy(), m.scale.numpy())
            if nominal.bounds is not None:
                pset = pset.with_bounds(*nominal.bounds)
            rp = robust_counterpart(nominal.problem, uncertain=nominal.uncertain, uset=pset)
            layer = RobustLayer.from_robust(rp, variables=nominal.variables, **self.layer_options)
            self._cache[key] = _Entry(pset, layer, nominal)
        return self._cache[key]

    def problem_set(self, uset: UncertaintySet) -> UncertaintySet:
        """The set in the problem's units (mapped and bounded) that the layer for ``uset`` uses."""
        return self._entry(uset).set

    def layer(self, uset: UncertaintySet) -> RobustLayer:
        """The cached robust layer for sets of ``uset``'s structure."""
        return self._entry(uset).layer

    def nominal(self, uset: UncertaintySet) -> NominalProblem:
        """The nominal problem behind the layer for ``uset`` (e.g. for perfect-foresight solves)."""
        return self._entry(uset).nominal

    # ------------------------------------------------------------------ numbers
    def problem_params(self, uset: UncertaintySet,
                       set_params: Sequence[torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """Checked ``set_params`` (predictor units) mapped to the problem's units, in float64."""
        expected = uset.parameters
        params = tuple(torch.as_tensor(p) for p in set_params)
        if len(params) != len(expected):
            names = ", ".join(p.name() for p in expected)
            raise ValueError(f"set_params must be ({names}) for {type(uset).__name__}, got "
                             f"{len(params)} tensors")
        for p, t in zip(expected, params, strict=True):
            if tuple(t.shape[-len(p.shape):]) != tuple(p.shape) or t.ndim not in (len(p.shape),
                                                                                  len(p.shape) + 1):
                raise ValueError(f"set_params {p.name()} must have shape {p.shape} or "
                                 f"(B, *{p.shape}), got {tuple(t.shape)}")
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"set_params {p.name()} contains NaN or inf values")
            if p.is_nonneg() and bool((t < 0).any()):
                raise ValueError(f"set_params {p.name()} must be non-negative")
        m = self.target_map
        if m is not None:
            dtype = params[0].dtype
            params = uset.image_params(params, m.shift.to(dtype), m.scale.to(dtype))
        return tuple(p.to(torch.float64) for p in params)

    def decide(self, uset: UncertaintySet, set_params: Sequence[torch.Tensor],
               x: torch.Tensor | None = None) -> LayerResult:
        """Robust decisions for a batch of sets of ``uset``'s family (params in predictor units)."""
        entry = self._entry(uset)
        return entry.layer(*self.problem_params(uset, set_params))

    def point_layer(self) -> RobustLayer:
        """The layer of the nominal problem itself: the uncertain data fixed to a point."""
        if self._point is None:
            nominal = self._nominal()
            others = [p for p in nominal.problem.parameters() if p.id != nominal.uncertain.id]
            if others:
                raise ValueError(f"nominal: a point decision needs the uncertain parameter to be "
                                 f"the problem's only parameter; it also has "
                                 f"{[p.name() for p in others]}")
            layer = RobustLayer(nominal.problem, [nominal.uncertain], nominal.variables,
                                **self.layer_options)
            self._point = (layer, nominal)
        return self._point[0]

    def decide_point(self, y: torch.Tensor, x: torch.Tensor | None = None) -> LayerResult:
        """Decisions of the nominal problem at the data ``y`` (predictor units, mapped to the
        problem's): at a point forecast this is the *nominal* decision (no robustness), at the
        true data the *perfect-foresight* decision."""
        y = torch.as_tensor(y)
        if not bool(torch.isfinite(y).all()):
            raise ValueError("y contains NaN or inf values")
        return self.point_layer()(self.to_problem_units(y).to(torch.float64))

    def task_loss(self, y: torch.Tensor, result: LayerResult,
                  x: torch.Tensor | None = None) -> torch.Tensor:
        """Realised cost (B,) of ``result``'s decisions under the true data ``y`` (predictor units)."""
        return self._loss(y, result, x)

    def decision_metrics(self, y: torch.Tensor, result: LayerResult,
                         x: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Per-member figures (name -> (B,)) of ``result``'s decisions under the true data ``y``
        beyond the loss (none unless ``metrics`` was given)."""
        return {} if self._metrics is None else dict(self._metrics(y, result, x))

    def objective_value(self, result: LayerResult) -> torch.Tensor:
        """The decision problem's optimal value (B,) in the task loss's units."""
        return result.value if self._objective is None else self._objective(result)

    def to_problem_units(self, y: torch.Tensor) -> torch.Tensor:
        """True data in the problem's units (identity without a ``target_map``)."""
        return y if self.target_map is None else self.target_map(y)
