"""Automatic robust counterparts: replace every affine occurrence of an uncertain parameter
by the support function of its uncertainty set.

Given ``min_x f(x, u)`` s.t. ``g_i(x, u) ≤ 0`` where the uncertain parameter ``u`` enters each
additive term affinely — ``f = f₀(x) + z(x)ᵀu`` with ``z`` affine in ``x`` — the robust problem
``min_x max_{u∈Ω} f`` s.t. ``g_i ≤ 0 ∀u∈Ω`` is exactly ``min_x f₀(x) + h_Ω(z(x))`` s.t.
``g_{i,0}(x) + h_Ω(z_i(x)) ≤ 0``, with ``h_Ω`` the support function (see DESIGN 2.4).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from cvxpy.atoms.affine.add_expr import AddExpression
from cvxpy.atoms.affine.binary_operators import MulExpression, multiply
from cvxpy.atoms.affine.hstack import Hstack
from cvxpy.atoms.affine.reshape import reshape as Reshape
from cvxpy.atoms.affine.sum import Sum
from cvxpy.atoms.affine.unary_operators import NegExpression
from cvxpy.constraints.nonpos import Inequality, NonNeg, NonPos
from cvxpy.expressions.expression import Expression
from cvxpy.expressions.leaf import Leaf

from tbro.errors import NonAffineUncertaintyError  # noqa: E402  (re-exported)
from tbro.sets.base import UncertaintySet


def substitute(expr: Expression, mapping: dict[int, Expression]) -> Expression:
    """Rebuild ``expr`` with the leaves whose ids are in ``mapping`` replaced."""
    if isinstance(expr, Leaf):
        return mapping.get(getattr(expr, "id", None), expr)
    if not any(_contains_ids(a, mapping) for a in expr.args):
        return expr
    return expr.copy([substitute(a, mapping) for a in expr.args])


def _contains_ids(expr: Expression, mapping: dict[int, Expression]) -> bool:
    return any(p.id in mapping for p in expr.parameters()) or any(
        v.id in mapping for v in expr.variables())


def _contains(expr: Expression, u: cp.Parameter) -> bool:
    return any(p.id == u.id for p in expr.parameters())


def _is_constant_scalar(e: Expression) -> bool:
    return not e.variables() and not e.parameters() and e.size == 1


def split_terms(expr: Expression) -> list[Expression]:
    """Split a sum into its additive terms (through negation, constant scalar factors, and
    ``sum(...)`` of a vector sum, of an ``hstack`` or of a reshaped scalar)."""
    if isinstance(expr, AddExpression):
        return [t for a in expr.args for t in split_terms(a)]
    if isinstance(expr, NegExpression):
        return [-t for t in split_terms(expr.args[0])]
    if isinstance(expr, Sum) and expr.axis is None:
        return _split_sum(expr)
    if isinstance(expr, (MulExpression, multiply)) and len(expr.args) == 2:
        a, b = expr.args
        if _is_constant_scalar(a) and isinstance(b, (AddExpression, NegExpression, Sum)):
            return [a * t for t in split_terms(b)]
        if _is_constant_scalar(b) and isinstance(a, (AddExpression, NegExpression, Sum)):
            return [t * b for t in split_terms(a)]
    return [expr]


def _split_sum(expr: Sum) -> list[Expression]:
    inner = expr.args[0]
    if inner.size == 1:
        return split_terms(inner)
    if isinstance(inner, Hstack):
        return [t for a in inner.args for t in split_terms(cp.sum(a))]
    if isinstance(inner, Reshape):
        return split_terms(cp.sum(inner.args[0]))
    if isinstance(inner, (AddExpression, NegExpression)):
        out: list[Expression] = []
        for t in split_terms(inner):
            if t.size == inner.size:
                out += split_terms(cp.sum(t)) if isinstance(t, (Hstack, Reshape)) else [cp.sum(t)]
            elif t.size == 1:  # a scalar broadcast over the vector
                out.append(inner.size * t)
            else:
                return [expr]
        return out
    return [expr]


def _check_affine_occurrence(term: Expression, u: cp.Parameter, where: str) -> None:
    """A term containing u must be affine in the variables and affine in u."""
    if not term.is_affine():
        raise NonAffineUncertaintyError(
            f"uncertain parameter '{u.name()}' appears in the non-affine expression "
            f"'{term}' ({where}); only terms affine in both the decision variables and "
            f"'{u.name()}' can be robustified exactly")
    mapping: dict[int, Expression] = {u.id: cp.Variable(u.shape)}
    for v in term.variables():
        mapping[v.id] = cp.Parameter(v.shape)
    probe = substitute(term, mapping)
    if not probe.is_affine():
        raise NonAffineUncertaintyError(
            f"uncertain parameter '{u.name()}' enters the expression '{term}' ({where}) "
            f"non-linearly; it must enter affinely")


def _is_const_zero(e: Expression) -> bool:
    return isinstance(e, cp.Constant) and not np.any(np.asarray(e.value))


def fold(expr: Expression) -> Expression:
    """``expr`` with variable- and parameter-free parts evaluated and products by an all-zero
    constant removed (the same function, fewer nodes). Substituting a unit vector for the
    uncertain parameter leaves terms such as ``0 @ x``; folding makes the coefficient of a
    coordinate that does not multiply ``x`` a plain number, and one that is identically zero a
    zero, so that sets can drop it (see :class:`tbro.ProductSet`)."""
    if not expr.variables() and not expr.parameters():
        return cp.Constant(np.asarray(expr.value, dtype=float).reshape(expr.shape))
    if isinstance(expr, AddExpression):
        args = [fold(a) for a in expr.args]
        keep = [a for a in args if not _is_const_zero(a)]
        if not keep:
            return cp.Constant(np.zeros(expr.shape))
        out = keep[0]
        for a in keep[1:]:
            out = out + a
        return out if out.shape == expr.shape else expr
    if isinstance(expr, NegExpression):
        a = fold(expr.args[0])
        return cp.Constant(np.zeros(expr.shape)) if _is_const_zero(a) else -a
    if isinstance(expr, (MulExpression, multiply)) and len(expr.args) == 2:
        a, b = (fold(x) for x in expr.args)
        if _is_const_zero(a) or _is_const_zero(b):
            return cp.Constant(np.zeros(expr.shape))
        return expr
    return expr


def coefficient_rows(term: Expression, u: cp.Parameter) -> list[Expression]:
    """The coefficient of each coordinate of ``u`` in the scalar affine term ``T(x, u)``, as
    folded scalar expressions (numbers where they do not depend on ``x``)."""
    n = u.size
    others = [p for p in term.parameters() if p.id != u.id]
    if not term.variables() and not others:
        # affine in u alone: the coefficients are numbers, read off by evaluation
        saved = u.value
        try:
            u.value = np.zeros(u.shape)
            base = float(term.value)
            out = []
            for i in range(n):
                e = np.zeros(n)
                e[i] = 1.0
                u.value = e.reshape(u.shape)
                out.append(cp.Constant(float(term.value) - base))
        finally:
            if saved is not None:
                u.value = saved
        return out
    zero = cp.Constant(np.zeros(u.shape))
    base = substitute(term, {u.id: zero})
    rows = []
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        rows.append(fold(substitute(term, {u.id: cp.Constant(e.reshape(u.shape))}) - base))
    return rows


def _direct_coefficient(term: Expression, u: cp.Parameter) -> Expression | None:
    """``b`` when the term is literally ``u @ b`` or ``b @ u`` (no expansion needed), else None."""
    if isinstance(term, MulExpression) and len(term.args) == 2:
        a, b = term.args
        if a is u and not _contains(b, u) and b.ndim == 1:
            return b
        if b is u and not _contains(a, u) and a.ndim == 1:
            return a
    return None


def linear_coefficient(term: Expression, u: cp.Parameter) -> tuple[Expression, Expression]:
    """For a scalar term ``T(x, u) = T(x, 0) + z(x)ᵀu`` return ``(z(x), T(x, 0))``."""
    direct = _direct_coefficient(term, u)
    if direct is not None:
        return direct, cp.Constant(0.0)
    base = fold(substitute(term, {u.id: cp.Constant(np.zeros(u.shape))}))
    return stack_rows(coefficient_rows(term, u)), base


def stack_rows(rows: list[Expression]) -> Expression:
    """One vector from scalar coefficient rows: a constant array when every row is a number."""
    if all(isinstance(r, cp.Constant) for r in rows):
        return cp.Constant(np.array([float(np.asarray(r.value).ravel()[0]) for r in rows]))
    return cp.hstack(rows)


def _data_only(term: Expression, u: cp.Parameter) -> bool:
    """True when ``term`` has no variables and no parameter other than ``u``."""
    return not term.variables() and all(p.id == u.id for p in term.parameters())


def _numeric_coefficients(term: Expression, u: cp.Parameter) -> tuple[np.ndarray, np.ndarray]:
    """``(base (m,), coefficients (m, n))`` of a term affine in ``u`` alone, by evaluation."""
    _check_affine_occurrence(term, u, "constraint")
    n, saved = u.size, u.value
    try:
        u.value = np.zeros(u.shape)
        base = np.asarray(term.value, dtype=float).reshape(-1)
        coef = np.empty((base.size, n))
        for i in range(n):
            e = np.zeros(n)
            e[i] = 1.0
            u.value = e.reshape(u.shape)
            coef[:, i] = np.asarray(term.value, dtype=float).reshape(-1) - base
    finally:
        if saved is not None:
            u.value = saved
    return base, coef


def _sum_rows(zs: list[list[Expression] | np.ndarray]) -> Expression:
    """Coordinate-wise sum of several terms' coefficient rows (expression rows or numeric
    vectors), folded, as one vector."""
    numbers = [z for z in zs if isinstance(z, np.ndarray)]
    exprs = [z for z in zs if not isinstance(z, np.ndarray)]
    if not exprs:
        return cp.Constant(np.sum(numbers, axis=0))
    if numbers:
        total = np.sum(numbers, axis=0)
        exprs = exprs + [[cp.Constant(float(v)) for v in total]]
    zs = exprs
    out = []
    for parts in zip(*zs, strict=True):
        total = parts[0]
        for p in parts[1:]:
            total = total + p
        out.append(fold(total) if len(parts) > 1 else total)
    return stack_rows(out)


@dataclass
class RobustProblem:
    """The robust counterpart of ``nominal`` over ``uset`` (a plain, DPP cvxpy problem).

    With several uncertain parameters, ``uncertains`` / ``usets`` list them all (``uncertain`` /
    ``uset`` are the first) and the uncertainty set is their product.
    """

    nominal: cp.Problem
    uncertain: cp.Parameter
    uset: UncertaintySet
    problem: cp.Problem
    n_occurrences: int
    notes: list[str] = field(default_factory=list)
    uncertains: tuple[cp.Parameter, ...] = ()
    usets: tuple[UncertaintySet, ...] = ()

    def __post_init__(self) -> None:
        if not self.uncertains:
            self.uncertains, self.usets = (self.uncertain,), (self.uset,)

    @property
    def parameters(self) -> list[cp.Parameter]:
        """The sets' parameters first (in order), then the nominal problem's other parameters."""
        set_params = [p for s in self.usets for p in s.parameters]
        skip = {p.id for p in set_params} | {u.id for u in self.uncertains}
        others = [p for p in self.nominal.parameters() if p.id not in skip]
        return set_params + others

    def show(self) -> str:
        """A readable listing of the reformulated problem (for debugging and hand checks)."""
        names = ", ".join(f"'{u.name()}' over {s!r}" for u, s in zip(self.uncertains, self.usets,
                                                                        strict=True))
        lines = [f"robust counterpart of {names} "
                 f"({self.n_occurrences} occurrence(s) replaced by support functions)",
                 str(self.problem)]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.show()


def robust_counterpart(problem: cp.Problem,
                       uncertain: cp.Parameter | Sequence[cp.Parameter],
                       uset: UncertaintySet | Sequence[UncertaintySet]) -> RobustProblem:
    """Build the exact robust counterpart of ``problem`` for ``uncertain ∈ uset``.

    ``uncertain`` may appear affinely in the objective (the worst case is taken: max for a
    Minimize problem, min for Maximize) and in inequality constraints (required for every u in
    the set). Equality constraints or non-affine occurrences are refused with an error naming
    the expression. Several uncertain parameters (lists of equal length) range over the product
    of their sets; since the support function of a product is the sum of the supports, they are
    robustified one after the other, exactly.
    """
    if isinstance(uncertain, (list, tuple)) or isinstance(uset, (list, tuple)):
        us = list(uncertain) if isinstance(uncertain, (list, tuple)) else [uncertain]
        sets = list(uset) if isinstance(uset, (list, tuple)) else [uset]
        if len(us) != len(sets) or not us:
            raise ValueError(f"uncertain and uset must be lists of equal, non-zero length, got "
                             f"{len(us)} and {len(sets)}")
        if len({u.id for u in us}) != len(us):
            raise ValueError("uncertain lists the same parameter twice")
        current, count, notes = problem, 0, []
        for u, st in zip(us, sets, strict=True):
            rp = _robust_one(current, u, st)
            current, count, notes = rp.problem, count + rp.n_occurrences, notes + rp.notes
        return RobustProblem(problem, us[0], sets[0], current, count, sorted(set(notes)),
                             tuple(us), tuple(sets))
    return _robust_one(problem, uncertain, uset)


def _check_robust_inputs(problem: cp.Problem, uncertain: cp.Parameter,
                         uset: UncertaintySet) -> None:
    if not isinstance(problem, cp.Problem):
        raise TypeError(f"problem must be a cvxpy Problem, got {type(problem).__name__}")
    if not isinstance(uncertain, cp.Parameter):
        raise TypeError(f"uncertain must be a cvxpy Parameter, got {type(uncertain).__name__}")
    if not isinstance(uset, UncertaintySet):
        raise TypeError(f"uset must be an UncertaintySet, got {type(uset).__name__}")
    if uncertain.ndim != 1 or uncertain.size != uset.n:
        raise ValueError(f"uncertain must be a vector parameter of size uset.n={uset.n}, "
                         f"got shape {uncertain.shape}")
    if uncertain.id not in {p.id for p in problem.parameters()}:
        raise ValueError(f"uncertain parameter '{uncertain.name()}' does not appear in problem")


def _zeroed(term: Expression, uncertain: cp.Parameter) -> Expression:
    """``term`` with the uncertain parameter set to zero (its certain part), folded."""
    return fold(substitute(term, {uncertain.id: cp.Constant(np.zeros(uncertain.shape))}))


def _robust_objective(objective: cp.Minimize | cp.Maximize, uncertain: cp.Parameter,
                      uset: UncertaintySet) -> tuple[cp.Minimize | cp.Maximize,
                                                     list[cp.Constraint], int]:
    """The worst-case objective, its support constraints and the occurrences replaced (0/1)."""
    minimize = isinstance(objective, cp.Minimize)
    sign = 1.0 if minimize else -1.0
    obj_terms, extra, zs = [], [], []
    for term in split_terms(objective.expr):
        if not _contains(term, uncertain):
            obj_terms.append(term)
            continue
        _check_affine_occurrence(term, uncertain, "objective")
        if term.size != 1:
            raise NonAffineUncertaintyError(f"objective term '{term}' is not scalar")
        direct = _direct_coefficient(term, uncertain)
        if direct is not None:
            obj_terms.append(cp.Constant(0.0))
            zs.append(direct)
        else:
            obj_terms.append(_zeroed(term, uncertain))
            zs.append(coefficient_rows(term, uncertain))
    count = 0
    if zs:
        # one worst case for the whole objective: h(Σ z_j), not Σ h(z_j)
        if len(zs) == 1 and not isinstance(zs[0], list):
            z = sign * zs[0]
        else:
            rows = [[z[i] for i in range(uncertain.size)] if not isinstance(z, list) else z
                    for z in zs]
            z = _sum_rows([[fold(sign * r) for r in rs] for rs in rows])
        h, cons = uset.support(z)
        obj_terms.append(sign * h)
        extra += cons
        count = 1
    expr = cp.sum(cp.hstack([cp.reshape(t, (1,), order="F") for t in obj_terms]))
    return (cp.Minimize(expr) if minimize else cp.Maximize(expr)), extra, count


def _robust_inequality(c: cp.Constraint, uncertain: cp.Parameter, uset: UncertaintySet
                       ) -> tuple[list[cp.Constraint], list[cp.Constraint], int]:
    """An uncertain inequality as one scalar worst-case row per entry: (rows, support
    constraints, occurrences replaced)."""
    if isinstance(c, Inequality):
        g = c.args[0] - c.args[1]
    elif isinstance(c, NonPos):
        g = c.args[0]
    elif isinstance(c, NonNeg):
        g = -c.args[0]
    else:
        raise NonAffineUncertaintyError(
            f"uncertain parameter '{uncertain.name()}' appears in the constraint '{c}' of "
            f"type {type(c).__name__}; only inequality constraints can hold for every "
            f"u in the set (a robust equality is generally infeasible)")
    terms = split_terms(g)
    flat_terms = [cp.reshape(t, (t.size,), order="F") if t.size > 1 else t for t in terms]
    m = max(t.size for t in terms)
    # terms in the uncertain data alone (a fixed coefficient, e.g. a load in a voltage row):
    # their base and coefficients are numbers, read off once per term, not once per row
    numeric = {k: _numeric_coefficients(ft, uncertain) for k, ft in enumerate(flat_terms)
               if _contains(ft, uncertain) and _data_only(ft, uncertain)}
    rows: list[cp.Constraint] = []
    extra: list[cp.Constraint] = []
    count = 0
    for i in range(m):
        row, zs = [], []
        for k, ft in enumerate(flat_terms):
            if k in numeric:
                base, coef = numeric[k]
                j = i if ft.size > 1 else 0
                row.append(cp.Constant(float(base[j])))
                zs.append(coef[j])
                continue
            ti = ft[i] if ft.size > 1 else ft
            if not _contains(ti, uncertain):
                row.append(ti)
                continue
            _check_affine_occurrence(ti, uncertain, f"constraint '{c}'")
            row.append(_zeroed(ti, uncertain))
            zs.append(coefficient_rows(ti, uncertain))
        if zs:
            h, cons = uset.support(_sum_rows(zs))
            row.append(h)
            extra += cons
            count += 1
        rows.append(cp.sum(cp.hstack([cp.reshape(r, (1,), order="F") for r in row])) <= 0)
    return rows, extra, count


def _robust_one(problem: cp.Problem, uncertain: cp.Parameter,
                uset: UncertaintySet) -> RobustProblem:
    _check_robust_inputs(problem, uncertain, uset)
    objective, extra, count = _robust_objective(problem.objective, uncertain, uset)
    constraints: list[cp.Constraint] = []
    for c in problem.constraints:
        if not _contains_expr_tree(c, uncertain):
            constraints.append(c)
            continue
        rows, cons, n = _robust_inequality(c, uncertain, uset)
        constraints += rows
        extra += cons
        count += n
    robust = cp.Problem(objective, constraints + extra)
    notes = []
    if not robust.is_dcp():
        raise NonAffineUncertaintyError("the robust counterpart is not DCP; check that the "
                                        "nominal problem is convex")
    if not robust.is_dpp():
        notes.append("the counterpart is not DPP: it can be solved but not used as a layer")
    return RobustProblem(problem, uncertain, uset, robust, count, notes)


def _sum(exprs: list[Expression]) -> Expression:
    out = exprs[0]
    for e in exprs[1:]:
        out = out + e
    return out


def _contains_expr_tree(c: cp.Constraint, u: cp.Parameter) -> bool:
    return any(p.id == u.id for p in c.parameters())
