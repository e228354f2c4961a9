"""A batched dense primal-dual interior-point QP solver in torch (the same code on CPU and GPU).

For every member of a batch at once it solves

    minimise ½ xᵀPx + qᵀx   subject to   E x = e,   G x + s = h,   s ≥ 0

(duals ``y`` free, ``z ≥ 0``; optimality ``Px + q + Eᵀy + Gᵀz = 0``, ``s ∘ z = 0``) by
Mehrotra's predictor-corrector method: each iteration factorises, per member, the reduced
Newton system

    [ P + Gᵀ diag(z / s) G + δI    Eᵀ  ] [Δx]
    [ E                            −δI ] [Δy]  =  rhs

once (batched LU) and solves it twice (predictor and corrector); the step keeps ``s, z > 0``
(fraction to the boundary 0.99). Members that have converged are frozen while the others go on,
so a batch costs as many iterations as its slowest member. ``δ`` is a tiny regularisation that
keeps the system solvable for LPs (``P = 0``) and rank-deficient ``E``.

Why not a library: the sparse solvers of :mod:`tbro.layers.qp_backend` solve one member per
call; on the small dense problems of the navigation planner the per-member Python and SciPy
overhead, not the arithmetic, dominated (``benchmarks/results/layer_speed_dense.md``), and
nothing here needs a host round trip, so a GPU runs the whole batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

DEFAULT_TOL = 1e-10
"""Stopping tolerance on the scaled primal residual, dual residual and complementarity gap."""
DEFAULT_MAX_ITER = 100
"""Iteration limit; members not converged by then are reported as failures."""
_STEP_FRACTION = 0.99


@dataclass
class IPMResult:
    """Primal-dual solutions (``x`` (B, n), ``y`` (B, me), ``z`` and ``s`` (B, mi)), whether each
    member met the tolerance (``converged``), and the iterations each member took."""

    x: Tensor
    y: Tensor
    z: Tensor
    s: Tensor
    converged: Tensor
    iterations: Tensor


def _inf(v: Tensor) -> Tensor:
    """Per-member ∞-norm of (B, k) (0 for k = 0)."""
    return v.abs().amax(1) if v.shape[1] else v.new_zeros(v.shape[0])


def _bmv(M: Tensor, v: Tensor) -> Tensor:
    """Batched matrix-vector product (B, r, c) @ (B, c) -> (B, r)."""
    return (M @ v.unsqueeze(-1)).squeeze(-1)


def scaled_residuals(P: Tensor, q: Tensor, E: Tensor, e: Tensor, G: Tensor, h: Tensor,
                     x: Tensor, y: Tensor, z: Tensor, s: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Per member ``(primal, dual, gap)`` residuals, each relative to the size of its terms."""
    Ex, Gx, Px = _bmv(E, x), _bmv(G, x), _bmv(P, x)
    aty = _bmv(E.transpose(1, 2), y) + _bmv(G.transpose(1, 2), z)
    primal = torch.maximum(_inf(Ex - e), _inf(Gx + s - h)) / (
        1.0 + torch.stack([_inf(Ex), _inf(e), _inf(Gx), _inf(h)]).amax(0))
    dual = _inf(Px + q + aty) / (1.0 + torch.stack([_inf(Px), _inf(q), _inf(aty)]).amax(0))
    pobj = 0.5 * (x * Px).sum(1) + (q * x).sum(1)
    gap = (s * z).sum(1) / (1.0 + pobj.abs())
    return primal, dual, gap


def _max_step(v: Tensor, dv: Tensor) -> Tensor:
    """Largest α ≤ 1 with ``v + α dv ≥ 0`` per member (v > 0)."""
    ratio = torch.where(dv < 0, -v / dv.clamp(max=-1e-300), torch.full_like(v, float("inf")))
    return ratio.amin(1).clamp(max=1.0) if v.shape[1] else v.new_ones(v.shape[0])


def solve_qp_batch(P: Tensor, q: Tensor, E: Tensor, e: Tensor, G: Tensor, h: Tensor,
                   tol: float = DEFAULT_TOL, max_iter: int = DEFAULT_MAX_ITER,
                   reg: float = 1e-12) -> IPMResult:
    """Solve the batch (shapes: P (B, n, n) symmetric PSD, q (B, n), E (B, me, n), e (B, me),
    G (B, mi, n), h (B, mi)); see the module docstring. Never raises for a member: an
    infeasible, unbounded or unconverged member has ``converged = False`` (its iterate is
    whatever the method reached, possibly non-finite)."""
    if not (tol > 0 and max_iter >= 1):
        raise ValueError(f"tol must be > 0 and max_iter >= 1, got {tol!r}, {max_iter!r}")
    B, n = q.shape
    me, mi = E.shape[1], G.shape[1]
    dt, dev = q.dtype, q.device
    Et, Gt = E.transpose(1, 2), G.transpose(1, 2)
    scale = 1.0 + torch.stack([P.abs().flatten(1).amax(1) if n else q.new_zeros(B),
                               _inf(E.flatten(1)), _inf(G.flatten(1))]).amax(0)
    delta = (reg * scale).view(B, 1, 1)
    eye_n = torch.eye(n, dtype=dt, device=dev)
    eye_e = torch.eye(me, dtype=dt, device=dev)

    def factor(H: Tensor) -> tuple[Tensor, Tensor]:
        K = torch.cat([torch.cat([H + delta * eye_n, Et], 2),
                       torch.cat([E, -delta * eye_e], 2)], 1)
        return torch.linalg.lu_factor(K)

    def solve(lu: tuple[Tensor, Tensor], rx: Tensor, ry: Tensor) -> tuple[Tensor, Tensor]:
        sol = torch.linalg.lu_solve(*lu, torch.cat([rx, ry], 1).unsqueeze(-1)).squeeze(-1)
        return sol[:, :n], sol[:, n:]

    # initial point (as CVXOPT): min ½xᵀPx + qᵀx + ½‖Gx − h‖² s.t. Ex = e, then shift s, z > 0
    x, y = solve(factor(P + Gt @ G), -q + _bmv(Gt, h), e)
    if mi == 0:
        z = s = q.new_zeros(B, 0)
        pr, du, gp = scaled_residuals(P, q, E, e, G, h, x, y, z, s)
        conv = (pr < tol) & (du < tol)
        return IPMResult(x, y, z, s, conv, torch.ones(B, dtype=torch.long, device=dev))
    r = h - _bmv(G, x)
    s = r + (1.0 - r.amin(1, keepdim=True)).clamp(min=0.0)
    z = -r + (1.0 + r.amax(1, keepdim=True)).clamp(min=0.0)
    done = torch.zeros(B, dtype=torch.bool, device=dev)
    conv = torch.zeros(B, dtype=torch.bool, device=dev)
    iters = torch.zeros(B, dtype=torch.long, device=dev)
    for _ in range(max_iter):
        pr, du, gp = scaled_residuals(P, q, E, e, G, h, x, y, z, s)
        finite = torch.isfinite(torch.stack([pr, du, gp])).all(0)
        newly = (pr < tol) & (du < tol) & (gp < tol) & finite
        conv = conv | (newly & ~done)
        done = done | newly | ~finite
        if bool(done.all()):
            break
        iters = iters + (~done).long()
        rd = _bmv(P, x) + q + _bmv(Et, y) + _bmv(Gt, z)
        re = _bmv(E, x) - e
        ri = _bmv(G, x) + s - h
        w = z / s
        lu = factor(P + Gt @ (w.unsqueeze(-1) * G))
        mu = (s * z).sum(1, keepdim=True) / mi

        def direction(rc: Tensor, lu=lu, w=w, rd=rd, re=re, ri=ri, s=s, z=z
                      ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
            # Δs = −ri − GΔx;  z∘Δs + s∘Δz = −rc;  PΔx + EᵀΔy + GᵀΔz = −rd;  EΔx = −re
            t = (-rc + z * ri) / s
            dx, dy = solve(lu, -rd - _bmv(Gt, t), -re)
            gdx = _bmv(G, dx)
            return dx, dy, t + w * gdx, -ri - gdx

        dx, dy, dz, ds = direction(s * z)
        a_aff = torch.minimum(_max_step(s, ds), _max_step(z, dz)).unsqueeze(1)
        mu_aff = ((s + a_aff * ds) * (z + a_aff * dz)).sum(1, keepdim=True) / mi
        sigma = (mu_aff / mu).clamp(0.0, 1.0) ** 3
        dx, dy, dz, ds = direction(s * z + ds * dz - sigma * mu)
        a = (_STEP_FRACTION * torch.minimum(_max_step(s, ds), _max_step(z, dz))).clamp(max=1.0)
        a = torch.where(done, torch.zeros_like(a), a).unsqueeze(1)
        x, y, z, s = x + a * dx, y + a * dy, z + a * dz, s + a * ds
    else:
        pr, du, gp = scaled_residuals(P, q, E, e, G, h, x, y, z, s)
        conv = conv | ((pr < tol) & (du < tol) & (gp < tol) & ~done)
    return IPMResult(x, y, z, s, conv, iters)
