"""Product set ``Ω₁ × Ω₂ × …`` over consecutive blocks of ``u``: support = sum of block supports.

Data of different kinds (a price profile and a net-load profile, say) often call for different set
families, and the product keeps each block's structure: ``h_{Ω₁×Ω₂}(z) = h_{Ω₁}(z₁) + h_{Ω₂}(z₂)``
exactly. A block whose direction is identically zero (a constraint in which only the other block's
data appear) contributes nothing and adds no variables, so a robust constraint that involves only
a box block stays as cheap as a box constraint even when another block is a PICNN set.
"""

from __future__ import annotations

from collections.abc import Sequence

import cvxpy as cp
import numpy as np
import torch
from cvxpy.atoms.affine.hstack import Hstack

from tbro.sets.base import UncertaintySet


def _is_zero(z: cp.Expression) -> bool:
    """True when ``z`` is a constant expression whose value is exactly zero."""
    if z.variables() or z.parameters():
        return False
    return bool(np.all(np.asarray(z.value) == 0))


def _block(z: cp.Expression, sl: slice) -> cp.Expression:
    """``z[sl]``, taken apart where ``z`` is a constant or a stack of scalar rows (as the robust
    builder writes coefficients), so that a block of zero rows is recognisably zero."""
    if not z.variables() and not z.parameters():
        return cp.Constant(np.asarray(z.value, dtype=float).reshape(z.shape)[sl])
    if isinstance(z, Hstack) and len(z.args) == z.size and all(a.size == 1 for a in z.args):
        rows = z.args[sl]
        if all(not r.variables() and not r.parameters() for r in rows):
            return cp.Constant(np.array([float(np.asarray(r.value).ravel()[0]) for r in rows]))
        return cp.hstack(rows)
    return z[sl]


class ProductSet(UncertaintySet):
    """The Cartesian product of ``sets``; block ``k`` is ``u[offsets[k] : offsets[k + 1]]``.

    The parameters are the blocks' parameters in block order, so a layer expects their tensors
    concatenated in that order.
    """

    def __init__(self, sets: Sequence[UncertaintySet]) -> None:
        sets = list(sets)
        if not sets:
            raise ValueError("sets must list at least one uncertainty set")
        for s in sets:
            if not isinstance(s, UncertaintySet):
                raise TypeError(f"sets must hold tbro UncertaintySets, got {type(s).__name__}")
        super().__init__(sum(s.n for s in sets))
        self.sets = sets
        self.offsets = np.cumsum([0] + [s.n for s in sets]).tolist()
        ids = [p.id for s in sets for p in s.parameters]
        if len(set(ids)) != len(ids):
            raise ValueError("sets share cvxpy parameters; give each block its own set object")

    # ------------------------------------------------------------------ structure
    def blocks(self) -> list[slice]:
        """The coordinate slice of each block."""
        return [slice(a, b) for a, b in zip(self.offsets[:-1], self.offsets[1:], strict=True)]

    @property
    def parameters(self) -> list[cp.Parameter]:
        return [p for s in self.sets for p in s.parameters]

    def _split(self, values: Sequence) -> list[list]:
        counts = [len(s.parameters) for s in self.sets]
        if len(values) != sum(counts):
            raise ValueError(f"ProductSet expects {sum(counts)} parameter values (blocks: "
                             f"{counts}), got {len(values)}")
        out, i = [], 0
        for c in counts:
            out.append(list(values[i: i + c]))
            i += c
        return out

    # ------------------------------------------------------------------ support
    def support(self, z: cp.Expression) -> tuple[cp.Expression, list[cp.Constraint]]:
        if z.shape != (self.n,):
            raise ValueError(f"z must have shape ({self.n},), got {z.shape}")
        total: cp.Expression | None = None
        cons: list[cp.Constraint] = []
        for s, sl in zip(self.sets, self.blocks(), strict=True):
            zb = _block(z, sl)
            if _is_zero(zb):
                continue
            h, c = s.support(zb)
            total = h if total is None else total + h
            cons += c
        return (cp.Constant(0.0) if total is None else total), cons

    def primal_constraints(self, u: cp.Variable, *values: np.ndarray) -> list[cp.Constraint]:
        cons: list[cp.Constraint] = []
        for s, sl, vals in zip(self.sets, self.blocks(), self._split(values), strict=True):
            ub = cp.Variable(s.n)
            cons += [ub == u[sl]] + s.primal_constraints(ub, *vals)
        return cons

    def contains(self, u: np.ndarray, *values: np.ndarray, tol: float = 1e-6) -> bool:
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n,):
            raise ValueError(f"u must have shape ({self.n},), got {u.shape}")
        return all(s.contains(u[sl], *vals, tol=tol)
                   for s, sl, vals in zip(self.sets, self.blocks(), self._split(values),
                                          strict=True))

    # ------------------------------------------------------------------ maps
    def _slices_of(self, a: np.ndarray | float | None, name: str) -> list:
        if a is None:
            return [None] * len(self.sets)
        arr = np.broadcast_to(np.asarray(a, dtype=float), (self.n,))
        return [arr[sl] for sl in self.blocks()]

    def image(self, shift: np.ndarray | None = None,
              scale: np.ndarray | None = None) -> ProductSet:
        shifts, scales = self._slices_of(shift, "shift"), self._slices_of(scale, "scale")
        return ProductSet([s.image(a, b) for s, a, b in zip(self.sets, shifts, scales,
                                                             strict=True)])

    def image_params(self, params: Sequence[torch.Tensor], shift: torch.Tensor,
                     scale: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Each block's parameters mapped by its slice of ``shift`` / ``scale``."""
        shift = torch.as_tensor(shift).expand(self.n) if torch.as_tensor(shift).ndim == 0 \
            else torch.as_tensor(shift)
        scale = torch.as_tensor(scale).expand(self.n) if torch.as_tensor(scale).ndim == 0 \
            else torch.as_tensor(scale)
        out: list[torch.Tensor] = []
        for s, sl, vals in zip(self.sets, self.blocks(), self._split(params), strict=True):
            out += list(s.image_params(vals, shift[..., sl], scale[..., sl]))
        return tuple(out)

    def with_bounds(self, lower: np.ndarray | float | None,
                    upper: np.ndarray | float | None) -> ProductSet:
        lows, ups = self._slices_of(lower, "lower"), self._slices_of(upper, "upper")
        return ProductSet([s.with_bounds(lo, up) for s, lo, up in zip(self.sets, lows, ups,
                                                                      strict=True)])

    def signature(self) -> tuple:
        return ("ProductSet", tuple(s.signature() for s in self.sets))

    def __repr__(self) -> str:
        return f"ProductSet({', '.join(repr(s) for s in self.sets)})"
