"""Partially input-convex neural network (Amos et al. 2017) and the exact lift of its sublevel sets."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tbro._validation import check_finite, check_shape


@dataclass
class PolyhedralLift:
    """``{y : g(x, y) ≤ q} = proj_y {(y, s) : A [y; s] ≤ b}``, batched over x.

    ``A`` is (B, m, n_y + n_aux) and ``b`` is (B, m); the last row is the output-layer row whose
    right-hand side carries ``q``.
    """

    A: torch.Tensor
    b: torch.Tensor
    n_y: int

    @property
    def n_aux(self) -> int:
        """Auxiliary variables of the lift (hidden units, plus n_y for the ε‖y‖₁ term)."""
        return self.A.shape[-1] - self.n_y

    @property
    def n_rows(self) -> int:
        """Inequality rows m of the lift."""
        return self.A.shape[-2]


def _inv_softplus(x: torch.Tensor) -> torch.Tensor:
    return x + torch.log(-torch.expm1(-x))


class PICNN(nn.Module):
    """Score ``g(x, y)``, convex in ``y`` for every ``x`` by construction (at all times).

    Layers (DESIGN 2.1): ``u_{l+1} = ReLU(R_l u_l + r_l)``,
    ``σ_{l+1} = ReLU(W_l σ_l + V_l y + b_l)`` with ``W_l = W̄_l diag([Ŵ_l u_l + w_l]_+)``,
    ``V_l = V̄_l diag(V̂_l u_l + v_l)``, ``b_l = B̄_l u_l + b̄_l``, and
    ``g = W_L σ_L + [V_L y] + b_L (+ ε‖y − ȳ‖₁)``. ``W̄_l = softplus(θ_l) > 0`` is a
    parametrisation, so convexity holds after every optimiser step without projection.
    """

    def __init__(self, x_dim: int, y_dim: int, hidden: int = 64, n_layers: int = 2,
                 y_in_output: bool = True, eps: float = 0.0) -> None:
        super().__init__()
        for name, v in (("x_dim", x_dim), ("y_dim", y_dim), ("hidden", hidden),
                        ("n_layers", n_layers)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if eps < 0 or not math.isfinite(eps):
            raise ValueError(f"eps must be a finite non-negative number, got {eps!r}")
        self.x_dim, self.y_dim, self.hidden, self.n_layers = x_dim, y_dim, hidden, n_layers
        self.y_in_output, self.eps = bool(y_in_output), float(eps)
        d, L = hidden, n_layers
        self.x_path = nn.ModuleList([nn.Linear(x_dim if l == 0 else d, d) for l in range(L)])
        # layer l = 0..L (L is the output layer); u_l has size x_dim for l = 0, else d
        udim = [x_dim] + [d] * L
        out = [d] * L + [1]
        self.w_gate = nn.ModuleList([nn.Linear(udim[l], d) for l in range(1, L + 1)])
        self.w_raw = nn.ParameterList([
            nn.Parameter(_inv_softplus(torch.rand(out[l], d) / math.sqrt(d) + 1e-3))
            for l in range(1, L + 1)])
        self.v_gate = nn.ModuleList([nn.Linear(udim[l], y_dim) for l in range(L + 1)])
        self.v_bar = nn.ParameterList([
            nn.Parameter(torch.randn(out[l], y_dim) / math.sqrt(y_dim)) for l in range(L + 1)])
        self.b_lin = nn.ModuleList([nn.Linear(udim[l], out[l]) for l in range(L + 1)])
        self.register_buffer("y_ref", torch.zeros(y_dim))

    @property
    def compact_sublevel_sets(self) -> bool:
        """True when every sublevel set is bounded whatever the weights: ``eps > 0`` and no
        linear ``V_L y`` output term (with ``y_in_output=True`` that term can outgrow ``ε‖y‖₁``)."""
        return self.eps > 0 and not self.y_in_output

    def w_bar(self, l: int) -> torch.Tensor:
        """Non-negative weight ``W̄_l`` (l = 1..L) acting on σ_l."""
        return F.softplus(self.w_raw[l - 1])

    def _layers(self, x: torch.Tensor) -> tuple[list[torch.Tensor | None], list[torch.Tensor],
                                                list[torch.Tensor]]:
        """Per-layer effective W_l (B, out, d) [None at l=0], V_l (B, out, n_y), b_l (B, out)."""
        us = [x]
        for lin in self.x_path:
            us.append(F.relu(lin(us[-1])))
        Ws: list[torch.Tensor | None] = [None]
        Vs, bs = [], []
        for l in range(self.n_layers + 1):
            u = us[l]
            if l >= 1:
                gate = F.relu(self.w_gate[l - 1](u))                     # (B, d)
                Ws.append(self.w_bar(l).unsqueeze(0) * gate.unsqueeze(1))
            vg = self.v_gate[l](u)                                      # (B, n_y)
            V = self.v_bar[l].unsqueeze(0) * vg.unsqueeze(1)
            if l == self.n_layers and not self.y_in_output:
                V = torch.zeros_like(V)
            Vs.append(V)
            bs.append(self.b_lin[l](u))
        return Ws, Vs, bs

    def _check(self, x: torch.Tensor, y: torch.Tensor | None = None) -> None:
        if not isinstance(x, torch.Tensor) or x.ndim != 2:
            raise ValueError(f"x must be a (B, {self.x_dim}) tensor, got shape "
                             f"{tuple(getattr(x, 'shape', ()))}")
        check_shape(x, (self.x_dim,), "x")
        check_finite(x, "x")
        if y is not None:
            if not isinstance(y, torch.Tensor) or y.ndim != 2:
                raise ValueError(f"y must be a (B, {self.y_dim}) tensor, got shape "
                                 f"{tuple(getattr(y, 'shape', ()))}")
            check_shape(y, (self.y_dim,), "y")
            check_finite(y, "y")
            if y.shape[0] != x.shape[0]:
                raise ValueError(f"x and y must have the same batch size, got {x.shape[0]} and "
                                 f"{y.shape[0]}")

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Batched score ``g(x, y)`` of shape (B,)."""
        self._check(x, y)
        Ws, Vs, bs = self._layers(x)
        sigma = None
        for l in range(self.n_layers):
            pre = torch.einsum("boy,by->bo", Vs[l], y) + bs[l]
            if sigma is not None:
                pre = pre + torch.einsum("bod,bd->bo", Ws[l], sigma)
            sigma = F.relu(pre)
        L = self.n_layers
        g = torch.einsum("bod,bd->bo", Ws[L], sigma) + torch.einsum("boy,by->bo", Vs[L], y) + bs[L]
        g = g.squeeze(-1)
        if self.eps > 0:
            g = g + self.eps * (y - self.y_ref).abs().sum(-1)
        return g

    score = forward

    def lift(self, x: torch.Tensor, q: torch.Tensor | float) -> PolyhedralLift:
        """Exact H-representation of ``{y : g(x, y) ≤ q}`` (DESIGN 2.2), differentiable in x, q.

        Variables ``[y; σ_1..σ_L; κ]`` (κ ∈ R^{n_y} only when eps > 0). Rows:
        ``−σ_l ≤ 0``; ``V_l y + W_l σ_l − σ_{l+1} ≤ −b_l``; ``±(y − ȳ) − κ ≤ 0``;
        ``V_L y + W_L σ_L + ε1ᵀκ ≤ q − b_L``.
        """
        self._check(x)
        B, d, L, n = x.shape[0], self.hidden, self.n_layers, self.y_dim
        q = torch.as_tensor(q, dtype=x.dtype)
        q = q.expand(B) if q.ndim == 0 else q
        if q.shape != (B,):
            raise ValueError(f"q must be a scalar or have shape ({B},), got {tuple(q.shape)}")
        check_finite(q, "q")
        Ws, Vs, bs = self._layers(x)
        n_k = n if self.eps > 0 else 0
        n_cols = n + L * d + n_k
        rows_A, rows_b = [], []
        sig = lambda l: slice(n + (l - 1) * d, n + l * d)  # noqa: E731 - column block of σ_l
        for l in range(1, L + 1):                            # σ_l ≥ 0
            A = x.new_zeros(B, d, n_cols)
            A[:, :, sig(l)] = -torch.eye(d, dtype=x.dtype)
            rows_A.append(A)
            rows_b.append(x.new_zeros(B, d))
        for l in range(L):                                   # σ_{l+1} ≥ W_l σ_l + V_l y + b_l
            A = x.new_zeros(B, d, n_cols)
            A[:, :, :n] = Vs[l]
            if l >= 1:
                A[:, :, sig(l)] = Ws[l]
            A[:, :, sig(l + 1)] = -torch.eye(d, dtype=x.dtype)
            rows_A.append(A)
            rows_b.append(-bs[l])
        if self.eps > 0:                                     # κ ≥ |y − ȳ|
            eye = torch.eye(n, dtype=x.dtype)
            for s in (1.0, -1.0):
                A = x.new_zeros(B, n, n_cols)
                A[:, :, :n] = s * eye
                A[:, :, n + L * d:] = -eye
                rows_A.append(A)
                rows_b.append((s * self.y_ref).to(x.dtype).expand(B, n))
        A = x.new_zeros(B, 1, n_cols)                        # output row
        A[:, :, :n] = Vs[L]
        A[:, :, sig(L)] = Ws[L]
        if self.eps > 0:
            A[:, :, n + L * d:] = self.eps
        rows_A.append(A)
        rows_b.append((q - bs[L].squeeze(-1)).unsqueeze(-1))
        return PolyhedralLift(torch.cat(rows_A, 1), torch.cat(rows_b, 1), n)

    @torch.no_grad()
    def min_score(self, x: torch.Tensor, lower: np.ndarray | None = None,
                  upper: np.ndarray | None = None) -> torch.Tensor:
        """``min_y g(x, y)`` (within optional bounds) per row of x, by one LP each on the lift.

        Returns ``-inf`` where the minimum is unbounded (no lower bound on g along a ray).
        """
        lift = self.lift(x, torch.zeros(x.shape[0], dtype=x.dtype))
        A = lift.A.double().numpy()
        b = lift.b.double().numpy()
        out = []
        for i in range(A.shape[0]):
            v = cp.Variable(A.shape[2])
            t = cp.Variable()
            # g(x,y) ≤ t  ⇔  the output row ≤ t (rhs of the last row is −b_L when q = 0)
            cons = [A[i, :-1] @ v <= b[i, :-1], A[i, -1] @ v - b[i, -1] <= t]
            if lower is not None:
                cons.append(v[: self.y_dim] >= lower)
            if upper is not None:
                cons.append(v[: self.y_dim] <= upper)
            prob = cp.Problem(cp.Minimize(t), cons)
            prob.solve(solver=cp.CLARABEL)
            if prob.status in ("unbounded", "unbounded_inaccurate"):
                out.append(-np.inf)
            elif prob.status in ("optimal", "optimal_inaccurate"):
                out.append(float(prob.value))
            else:
                raise RuntimeError(f"min-score LP for row {i} ended with status {prob.status}")
        return torch.tensor(out, dtype=x.dtype)
