"""The canonical form of a DPP problem: a constant sparse affine map parameters → solver data.

cvxpy canonicalises a DPP problem once into tensors that map the flattened parameter vector
``θ = [vec_F(p_1); …; vec_F(p_k); 1]`` linearly to the data of

    minimise ½ xᵀ P x + qᵀ x + d   subject to   A x + b ∈ K

(cvxpy's sign convention; ``K`` a product of zero, non-negative and second-order cones). Because
the map is linear and constant, it is applied in torch (differentiable for free) and only the
solve ``(P, q, A, b) → x`` needs an adjoint. Solvers use the form ``A' x + s = b'``, ``s ∈ K``
with ``A' = −A``, ``b' = b``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
import torch

from tbro.errors import DPPError, SolverFailure, UnsupportedProblemError


class _SparseMatmul(torch.autograd.Function):
    """``M @ X`` for a constant scipy matrix M and a torch matrix X (gradient Mᵀ G)."""

    @staticmethod
    def forward(ctx: Any, m: sp.csr_matrix, mt: sp.csr_matrix, x: torch.Tensor) -> torch.Tensor:
        ctx.mt = mt
        return torch.from_numpy(np.asarray(m @ x.detach().cpu().numpy())).to(x)

    @staticmethod
    def backward(ctx: Any, g: torch.Tensor) -> tuple[None, None, torch.Tensor]:
        return None, None, torch.from_numpy(np.asarray(ctx.mt @ g.detach().cpu().numpy())).to(g)


def sparse_matmul(m: sp.csr_matrix, mt: sp.csr_matrix, x: torch.Tensor) -> torch.Tensor:
    """Differentiable product of a constant sparse matrix with ``x`` (shape (cols, B))."""
    return _SparseMatmul.apply(m, mt, x)


@dataclass(frozen=True)
class ConeDims:
    """Row counts of the cone blocks, in cvxpy's order: zero, non-negative, second-order."""

    zero: int
    nonneg: int
    soc: tuple[int, ...]

    @property
    def m(self) -> int:
        return self.zero + self.nonneg + sum(self.soc)

    @property
    def is_qp(self) -> bool:
        """True when the problem is an LP/QP (only equality and inequality rows)."""
        return not self.soc


class CanonicalProblem:
    """Canonical data of a DPP problem, as a constant sparse affine map of its parameters.

    ``quad_obj=True`` keeps a quadratic objective as ``P`` (the QP form, canonicalised for
    Clarabel); ``quad_obj=False`` turns it into second-order cones (the pure conic form that
    diffcp differentiates). Raises ``ValueError`` for cones other than zero / non-negative / SOC.
    """

    def __init__(self, problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], quad_obj: bool = True) -> None:
        self.problem = problem
        self.parameters = list(parameters)
        self.variables = list(variables)
        self.quad_obj = quad_obj
        solver = cp.CLARABEL if quad_obj else cp.SCS
        opts = None if quad_obj else {"use_quad_obj": False}
        if not problem.is_dcp(dpp=True):
            raise DPPError("problem must be DPP (problem.is_dcp(dpp=True) is False): each "
                           "parameter may multiply a variable at most once and enter affinely")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            data, chain, _ = problem.get_problem_data(solver=solver, solver_opts=opts)
        if any("not DPP" in str(w.message) for w in caught):
            raise DPPError("problem is not DPP under cvxpy's canonicalisation (e.g. a parameter "
                             "inside a quadratic form); rewrite it so parameters enter affinely")
        pp = data[cp.settings.PARAM_PROB]
        dims = data["dims"]
        if dims.exp or dims.psd or dims.p3d or getattr(dims, "pnd", None):
            raise UnsupportedProblemError("only zero, non-negative and second-order cones are "
                                          "supported; the "
                             f"problem has {dims}")
        if getattr(pp, "lb_tensor", None) is not None or getattr(pp, "ub_tensor", None) is not None:
            raise UnsupportedProblemError("cvxpy extracted variable bounds from the constraints; "
                                          "the canonical "
                             "form would drop them")
        self.dims = ConeDims(int(dims.zero), int(dims.nonneg), tuple(int(k) for k in dims.soc))
        # rows of each canonical constraint (cvxpy keeps the ids of the user's constraints)
        self._constraint_rows: dict[int, slice] = {}
        offset = 0
        for con in pp.constraints:
            self._constraint_rows[con.id] = slice(offset, offset + int(con.size))
            offset += int(con.size)
        self.sense = 1.0 if isinstance(problem.objective, cp.Minimize) else -1.0
        self.n = int(pp.x.size)

        pid_map = {k: v[0] for k, v in chain.compose_param_id_map().items()}
        cols = pp.param_id_to_col
        self.theta_size = int(pp.total_param_size) + 1  # with the trailing constant 1
        self._param_slices: list[slice] = []
        for p in self.parameters:
            c = cols[pid_map.get(p.id, p.id)]
            self._param_slices.append(slice(c, c + p.size))
        # parameters in column order, so that θ is built by one concatenation
        self._param_order = sorted(range(len(self.parameters)),
                                   key=lambda i: self._param_slices[i].start)
        vid_map = {k: v[0] for k, v in chain.compose_var_id_map().items()}
        self.var_slices = []
        for v in self.variables:
            c = pp.var_id_to_col[vid_map.get(v.id, v.id)]
            self.var_slices.append(slice(c, c + v.size))

        # q (with the constant d as its last entry): dense rows of a (n+1, θ) matrix
        self.q_map = sp.csr_matrix(pp.q)
        # A: values of the CSC structure of [A | b] (m × (n+1))
        pp.reduced_A.cache()
        self.A_map = sp.csr_matrix(pp.reduced_A.reduced_mat)
        indices, indptr, shape = pp.reduced_A.problem_data_index
        self.A_indices, self.A_indptr = np.asarray(indices), np.asarray(indptr)
        self.m = int(shape[0])
        assert self.m == self.dims.m and int(shape[1]) == self.n + 1
        ab = sp.csc_matrix((np.ones(len(self.A_indices)), self.A_indices, self.A_indptr),
                           shape=(self.m, self.n + 1))
        self._b_start = int(self.A_indptr[self.n])
        self.b_rows = self.A_indices[self._b_start:]
        self.A_shape = ab.shape
        #: row / column of each structural value of A (the [A|b] values before ``_b_start``)
        self.A_rows = self.A_indices[: self._b_start]
        self.A_cols = np.repeat(np.arange(self.n), np.diff(self.A_indptr[: self.n + 1]))
        # P: values of the CSC structure of the (symmetric) n × n matrix, or none
        self.P_map = None
        if quad_obj and pp.reduced_P is not None and pp.reduced_P.matrix_data is not None:
            pp.reduced_P.cache()
            if pp.reduced_P.reduced_mat is not None and pp.reduced_P.problem_data_index is not None:
                self.P_map = sp.csr_matrix(pp.reduced_P.reduced_mat)
                pi, pptr, _ = pp.reduced_P.problem_data_index
                self.P_indices, self.P_indptr = np.asarray(pi), np.asarray(pptr)
                #: row / column of each structural value of P (numpy and torch, for value())
                self.P_rows = self.P_indices
                self.P_cols = np.repeat(np.arange(self.n), np.diff(self.P_indptr))
                self._P_rows_t = torch.from_numpy(self.P_rows.astype(np.int64))
                self._P_cols_t = torch.from_numpy(self.P_cols.astype(np.int64))
        self._maps_t = {k: (m, sp.csr_matrix(m.T)) for k, m in
                        (("q", self.q_map), ("A", self.A_map), ("P", self.P_map)) if m is not None}

    def constraint_rows(self, constraint: cp.Constraint) -> slice:
        """The solver-form rows of one of the problem's constraints (for reading its duals)."""
        rows = self._constraint_rows.get(constraint.id)
        if rows is None:
            raise ValueError(f"constraint '{constraint}' is not a constraint of the canonical "
                             "problem (cvxpy rewrote it; only constraints kept as written have "
                             "duals)")
        return rows

    # -- parameters → data -------------------------------------------------------------------
    def theta(self, tensors: Sequence[torch.Tensor]) -> torch.Tensor:
        """The stacked parameter vectors, shape (θ, B); each tensor has a leading batch dim."""
        b = tensors[0].shape[0]
        ref = tensors[0]
        pieces = []
        for i in self._param_order:  # concatenation keeps autograd flowing into every parameter
            t = tensors[i]
            flat = t.reshape(b, -1) if t.ndim <= 2 else t.permute(0, *range(t.ndim - 1, 0, -1)
                                                                  ).reshape(b, -1)
            pieces.append(flat.T)
        pieces.append(torch.ones(1, b, dtype=ref.dtype, device=ref.device))
        out = torch.cat(pieces, 0)
        assert out.shape[0] == self.theta_size
        return out

    def data(self, tensors: Sequence[torch.Tensor]) -> tuple[torch.Tensor | None, torch.Tensor,
                                                              torch.Tensor]:
        """``(P values (B, nnzP) or None, q with d (B, n+1), [A|b] CSC values (B, nnzA))``."""
        th = self.theta(tensors)
        q = sparse_matmul(*self._maps_t["q"], th).T
        a = sparse_matmul(*self._maps_t["A"], th).T
        p = sparse_matmul(*self._maps_t["P"], th).T if "P" in self._maps_t else None
        return p, q, a

    # -- per-member matrices (numpy) -----------------------------------------------------------
    def matrices(self, p_vals: np.ndarray | None, a_vals: np.ndarray
                 ) -> tuple[sp.csc_matrix, sp.csc_matrix, np.ndarray]:
        """Solver-form ``(P, A', b')`` of one member: ``A' = −A`` and ``b' = b``."""
        ab = sp.csc_matrix((a_vals, self.A_indices, self.A_indptr), shape=self.A_shape)
        a = -ab[:, : self.n]
        b = np.zeros(self.m)
        b[self.b_rows] = a_vals[self._b_start:]
        if p_vals is None:
            p = sp.csc_matrix((self.n, self.n))
        else:
            p = sp.csc_matrix((p_vals, self.P_indices, self.P_indptr), shape=(self.n, self.n))
        return p, sp.csc_matrix(a), b

    def dense_matrices(self, p_vals: np.ndarray | None, a_vals: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Solver-form ``(P, A', b')`` of one member as dense column-major arrays: the same
        matrices as :meth:`matrices`, for small problems, where building SciPy matrices costs
        more than the solve (``benchmarks/results/layer_speed_small_qp.md``)."""
        if not hasattr(self, "_dense_index"):
            a_idx = self.A_cols * self.m + self.A_rows  # column-major flat index
            p_idx = (self.P_cols * self.n + self.P_rows) if self.P_map is not None else None
            self._dense_index = (a_idx, len(np.unique(a_idx)) == len(a_idx), p_idx,
                                 p_idx is None or len(np.unique(p_idx)) == len(p_idx))
        a_idx, a_unique, p_idx, p_unique = self._dense_index
        a = np.zeros((self.m, self.n), order="F")
        flat = a.T.reshape(-1)  # a view: a.T is C-contiguous
        if a_unique:
            flat[a_idx] = -a_vals[: self._b_start]
        else:  # repeated entries add up, as in a SciPy matrix
            np.add.at(flat, a_idx, -a_vals[: self._b_start])
        b = np.zeros(self.m)
        b[self.b_rows] = a_vals[self._b_start:]
        p = np.zeros((self.n, self.n), order="F")
        if p_vals is not None and p_idx is not None:
            pflat = p.T.reshape(-1)
            if p_unique:
                pflat[p_idx] = p_vals
            else:
                np.add.at(pflat, p_idx, p_vals)
        return p, a, b

    def a_value_grad(self, grad_a: sp.spmatrix, grad_b: np.ndarray) -> np.ndarray:
        """Map gradients w.r.t. the solver-form ``A'`` (sparse) and ``b'`` back to the [A|b] values.

        ``grad_a`` must be given on (a superset of) A's sparsity; entries outside it are dropped.
        """
        vals = np.asarray(sp.csc_matrix(grad_a)[self.A_rows, self.A_cols]).ravel()
        return np.concatenate([-vals, grad_b[self.b_rows]])

    def recover(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Original variables (B, *shape) from canonical solutions x (B, n), Fortran order."""
        out = []
        for v, s in zip(self.variables, self.var_slices, strict=True):
            flat = x[:, s]
            if len(v.shape) <= 1:
                out.append(flat.reshape(x.shape[0], *v.shape))
            else:
                out.append(flat.reshape(x.shape[0], *reversed(v.shape)).permute(
                    0, *range(len(v.shape), 0, -1)))
        return tuple(out)

    def value(self, p_vals: torch.Tensor | None, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Objective ``sense · (½xᵀPx + qᵀx + d)`` per member, in torch (differentiable)."""
        v = (q[:, :-1] * x).sum(1) + q[:, -1]
        if p_vals is not None:
            v = v + 0.5 * (p_vals * x[:, self._P_rows_t] * x[:, self._P_cols_t]).sum(1)
        return self.sense * v


def canonical_qp(problem: cp.Problem, parameters: Sequence[cp.Parameter],
                 variables: Sequence[cp.Variable], backend: str) -> CanonicalProblem:
    """The canonical form of an LP/QP for the QP backends (quadratic objective kept);
    :class:`~tbro.errors.SolverFailure` naming ``backend`` for a problem with cones."""
    canon = CanonicalProblem(problem, parameters, variables, quad_obj=True)
    if not canon.dims.is_qp:
        raise SolverFailure(f"the {backend!r} backend takes LP/QP problems only; this problem "
                            "has second-order cones (use backend='conic')")
    return canon
